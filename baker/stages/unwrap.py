"""Stage unwrap: Scene -> Atlas (lightmap UVs, charts, atlas sizes).

xatlas unwraps the world-space triangles of every primitive instance, so that texel density is in
world metres and a mesh used by several nodes gets lightmap space of its own per instance. With
`texel_size` set, xatlas packs at that density into atlases of at most `max_size` texels a side
(several when one would be larger); without it, everything is fitted into one atlas of
`resolution` texels, the charts packed by their bilinear footprints (stages.packing) unless
`--packing xatlas` or xatlas's own fit packs one denser. An existing TEXCOORD_1 is reused (stages.existing_uvs) when every instance
has one that lies in [0, 1] and no two triangles cover the same texel centre, unless `force_unwrap`.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import xatlas
from numba import njit

from lightbake.core import isolate
from lightbake.core.data import Atlas, Scene
from lightbake.core.errors import BakeError
from lightbake.core.rows import unique_rows
from lightbake.core.settings import Settings
from lightbake.rays.raster import cross2 as _cross2
from lightbake.stages import existing_uvs, nets, packing

log = logging.getLogger(__name__)
STAGE = "unwrap"


def unwrap(scene: Scene, settings: Settings, notes: list | None = None) -> Atlas:
    """notes: a list that receives a line for each xatlas crash survived (core.isolate: xatlas
    runs in a forked child, and again if that crashes)."""
    if not settings.force_unwrap:
        atlas, why = existing_uvs.atlas(scene, settings, _lightmapped(scene))
        if atlas is not None:
            log.info("unwrap: reusing TEXCOORD_1 of every primitive")
            if notes is not None and (density_scale(scene) != 1).any():
                notes.append("unwrap: a node's scale setting is not applied: every primitive's own TEXCOORD_1 is reused "
                             "(--unwrap unwraps anew at the scaled density)")
            if notes is not None and settings.join_creases:
                notes.append("unwrap: --join-creases is not applied: every primitive's own TEXCOORD_1 is reused "
                             "(--unwrap unwraps anew)")
            return without_lightmap(scene, atlas)
        log.info("unwrap: %s; unwrapping with xatlas", why)
    atlas, inner = isolate.run(STAGE, "xatlas", _noted_xatlas, scene, settings, notes=notes)
    if notes is not None:
        notes.extend(inner)  # crashes survived by the charting processes inside the child
    return without_lightmap(scene, atlas)


def _noted_xatlas(scene: Scene, settings: Settings):
    """_xatlas and the notes it made (run in a child process: its list is not the caller's)."""
    notes = []
    return _xatlas(scene, settings, notes), notes


def _lightmapped(scene: Scene) -> np.ndarray:
    """(p,) bool: the instances that get lightmap space."""
    lm = scene.instances.lightmapped
    return np.ones(len(scene.instances), bool) if lm is None else lm


def density_scale(scene: Scene) -> np.ndarray:
    """(p,) float64 per instance: the factor on the atlas's texel density its node's `scale`
    setting asks for (Scene.node_settings; 1 without settings)."""
    settings = scene.node_settings()
    return np.ones(len(scene.instances)) if settings is None else np.asarray(settings.scale, np.float64)


def without_lightmap(scene: Scene, atlas: Atlas) -> Atlas:
    """The atlas with no export vertices (vertex_map, indices, vertex_uv None) for the instances
    whose node says lightmap = false: they keep their charts and texels, so that they cast
    shadows and bounce light as patches, but the export leaves their primitives as they were (no
    TEXCOORD_1, no lightmap on their material)."""
    settings = scene.node_settings()
    if settings is None or settings.lightmap.all():
        return atlas
    hide = ~np.asarray(settings.lightmap, bool)
    keep = lambda rows: [None if hide[i] else r for i, r in enumerate(rows)]  # noqa: E731
    return dataclasses.replace(atlas, vertex_map=keep(atlas.vertex_map), indices=keep(atlas.indices),
                               vertex_uv=keep(atlas.vertex_uv))


def _instance_vertices(scene: Scene, i: int) -> tuple[np.ndarray, np.ndarray]:
    """World positions (v, 3) of instance i's source vertices and its faces (t, 3)."""
    s, c = scene.instances.first_triangle[i], scene.instances.triangle_count[i]
    faces = scene.corner_vertex[s:s + c]
    verts = np.zeros((scene.instances.vertex_count[i], 3), np.float64)
    verts[faces.reshape(-1)] = scene.positions[s:s + c].reshape(-1, 3)
    return verts, faces


HARD_ANGLE = 88.0  # degrees: edges sharper than this stay chart boundaries (Unity's default hard angle)
_FAN_AT_MOST = 512  # corners at one position beyond which the smoothing compares them in a loop


def chart_input(verts: np.ndarray, faces: np.ndarray, hard_angle: float | None = None):
    """What xatlas charts for a mesh of world positions verts (v, 3) and faces (t, 3): positions
    (v', 3), faces (t, 3) in the same order, and vertex normals (v', 3) that are smooth across
    every edge whose dihedral angle is under hard_angle degrees and split across sharper ones.
    xatlas splits charts at normal seams (a vertex's normal differing between the faces that meet
    there): the input's normals put one at every flat-shaded facet edge and UV0 seam, so low-poly
    art came out as a chart per facet. Here each corner's normal is the area-weighted mean of the
    face normals at its position (corners welded by position) within hard_angle of its own face's;
    corners with the same position and normal share a vertex. Face order is kept (xatlas keeps
    it too), so the charts' uvs map back to the source corners."""
    hard_angle = HARD_ANGLE if hard_angle is None else hard_angle
    v = np.asarray(verts, np.float64)
    f = np.asarray(faces, np.int64)
    t = len(f)
    if t == 0:
        return v.astype(np.float32), f.astype(np.uint32), np.zeros_like(v, np.float32)
    weld = nets.weld_ids(v)
    p = v[f]
    cross = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    area = np.linalg.norm(cross, axis=1)
    unit = cross / np.maximum(area, 1e-300)[:, None]
    corner_pos = weld[f].reshape(-1)  # (3t,) welded position of each corner
    corner_face = np.repeat(np.arange(t), 3)
    order = np.argsort(corner_pos, kind="stable")
    sorted_pos = corner_pos[order]
    starts = np.r_[0, np.flatnonzero(sorted_pos[1:] != sorted_pos[:-1]) + 1]
    sizes = np.diff(np.r_[starts, len(order)])
    cos_hard = np.cos(np.radians(hard_angle))
    normal = np.zeros((3 * t, 3))
    small = sizes <= _FAN_AT_MOST
    _smooth_normals(order, starts[small], sizes[small], corner_face, unit, area, cos_hard, normal)
    for k in np.flatnonzero(~small):  # a fan of hundreds of faces (a cone's tip): compared in a loop
        cs = order[starts[k]:starts[k] + sizes[k]]
        u = unit[corner_face[cs]]
        normal[cs] = ((u @ u.T) >= cos_hard) @ (u * area[corner_face[cs], None])
    length = np.linalg.norm(normal, axis=1)
    flat = length <= 1e-300
    normal[flat] = unit[corner_face[flat]]
    normal /= np.maximum(np.linalg.norm(normal, axis=1), 1e-300)[:, None]
    key = np.concatenate([corner_pos[:, None], np.round(normal * (1 << 16)).astype(np.int64)], 1)
    _, first_corner, vertex = unique_rows(key, return_index=True, return_inverse=True)
    vertex = vertex.reshape(-1)
    return (v[f.reshape(-1)[first_corner]].astype(np.float32), vertex.reshape(t, 3).astype(np.uint32),
            normal[first_corner].astype(np.float32))


@njit(nogil=True, cache=True, error_model="numpy")
def _smooth_normals(order, starts, sizes, corner_face, unit, area, cos_hard, normal):
    """normal[c] += unit[g] * area[g] for every corner c and every corner of its group (the corners
    at one welded position: order[start:start + size] for each group) whose face g is within the
    hard angle of c's (dot of the unit normals >= cos_hard), c itself too, in the group's order."""
    for k in range(len(starts)):
        a, n = starts[k], sizes[k]
        for p in range(a, a + n):
            c = order[p]
            fc = corner_face[c]
            for q in range(a, a + n):
                g = corner_face[order[q]]
                dot = unit[fc, 0] * unit[g, 0] + unit[fc, 1] * unit[g, 1] + unit[fc, 2] * unit[g, 2]
                if dot >= cos_hard:
                    for axis in range(3):
                        normal[c, axis] += unit[g, axis] * area[g]


# xatlas.ChartOptions set apart from its defaults (max_cost 2, max_iterations 1): charts grow
# further before xatlas starts a new one (benchmarks/unwrap.py --assets; docs/benchmarks.md).
CHART_OPTIONS: dict = {"max_cost": 8.0, "max_iterations": 2}


def chart_options():
    """xatlas's chart options with CHART_OPTIONS set."""
    opts = xatlas.ChartOptions()
    for name, value in CHART_OPTIONS.items():
        setattr(opts, name, value)
    return opts


def _source_vertices(source_faces: np.ndarray, indices: np.ndarray, uvs: np.ndarray):
    """Output vertices from the source corners (t, 3) and xatlas's faces (t, 3) over its vertices
    with uvs (v'', 2): one vertex per distinct (source vertex, xatlas vertex) pair. Returns
    (vertex map (v',) source vertex, faces (t, 3) into it, uv (v', 2), xatlas vertex of each (v',))."""
    n = max(len(uvs), 1)
    key = source_faces.reshape(-1).astype(np.int64) * n + indices.reshape(-1).astype(np.int64)
    uniq, inv = np.unique(key, return_inverse=True)
    xv = uniq % n
    return (uniq // n).astype(np.int32), inv.reshape(-1, 3).astype(np.int32), uvs[xv].astype(np.float32), xv


TWO_STEP_TRIANGLES = 100_000  # with --cache, scenes this big chart each mesh on its own, cached
PARALLEL_TRIANGLES = 5_000  # scenes this big chart their meshes in worker processes (with threads > 1)


def chart_instance(verts: np.ndarray, faces: np.ndarray, cache_dir: str | None = None):
    """xatlas's charts of one mesh on its own: (vertex map (v',), faces (t, 3), uv (v', 2)) with
    uv in units of the mesh's own diagonal, the same scale on u and v. The mesh is recentred and
    scaled to a unit diagonal first, so the charts do not depend on where it stands or its size;
    with cache_dir the result is kept under the SHA-256 of that normalised mesh."""
    import hashlib
    import os
    lo, hi = verts.min(0), verts.max(0)
    d = float(np.linalg.norm(hi - lo)) or 1.0
    local = ((verts - (lo + hi) / 2) / d).astype(np.float32)
    f = np.ascontiguousarray(faces, np.uint32)
    path = None
    if cache_dir:
        key = hashlib.sha256(b"lightbake-chart-2" + repr((HARD_ANGLE, sorted(CHART_OPTIONS.items()))).encode()
                             + str(xatlas.__version__).encode()
                             + local.tobytes() + f.tobytes())
        path = os.path.join(cache_dir, "charts", key.hexdigest()[:48] + ".npz")
        try:
            with np.load(path) as z:
                return z["vmap"], z["faces"], z["uv"]
        except (OSError, ValueError, KeyError):
            pass  # not there, or damaged: chart again
    a = xatlas.Atlas()
    a.add_mesh(*chart_input(local, f))
    pack = xatlas.PackOptions()
    pack.resolution = 64  # only the charts' shapes are kept (packing them finer costs time for nothing)
    try:
        a.generate(chart_options(), pack)
    except Exception as e:  # xatlas raises RuntimeError on meshes it cannot chart
        raise BakeError(STAGE, f"xatlas failed ({e})") from None
    _, out_faces, uv = a[0]
    vmap, out_faces, uv, _ = _source_vertices(f, out_faces, uv)
    uv = uv.astype(np.float64) * np.array([a.width, a.height], np.float64)  # xatlas divides u and v apart
    p = local.astype(np.float64)
    fi = f.astype(np.int64)
    world = 0.5 * np.linalg.norm(np.cross(p[fi[:, 1]] - p[fi[:, 0]], p[fi[:, 2]] - p[fi[:, 0]]), axis=1).sum()
    t = uv[out_faces.astype(np.int64)]
    area_uv = 0.5 * np.abs(_cross2(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])).sum()
    if area_uv > 0 and world > 0:
        uv *= np.sqrt(world / area_uv)
    result = (vmap.astype(np.int32), out_faces.astype(np.int32), uv.astype(np.float32))
    if path is not None:
        import tempfile
        try:
            os.makedirs(os.path.dirname(path), exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path), suffix=".npz")
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, vmap=result[0], faces=result[1], uv=result[2])
            os.replace(tmp, path)
        except OSError as e:
            log.warning("unwrap: cannot cache charts in %s (%s)", cache_dir, e)
    return result


def _chart_all(scene: Scene, settings: Settings, baked: np.ndarray, notes: list | None = None) -> dict:
    """chart_instance of every lightmapped instance; big scenes in `threads` forked processes
    (core.isolate, which also works inside daemonic ones, such as a Dask worker), each charting a
    share of the meshes balanced by triangles, the biggest first."""
    jobs = {int(i): _instance_vertices(scene, i) for i in np.flatnonzero(baked)}
    total = sum(len(f) for _, f in jobs.values())
    if settings.threads > 1 and len(jobs) > 1 and total >= PARALLEL_TRIANGLES:
        n = min(settings.threads, len(jobs))
        shares, load = [[] for _ in range(n)], [0] * n
        for i in sorted(jobs, key=lambda i: -len(jobs[i][1])):
            k = load.index(min(load))
            shares[k].append(i)
            load[k] += len(jobs[i][1])
        done = isolate.run_many(STAGE, "xatlas (charting)", _chart_share,
                                [([jobs[i] for i in share], settings.cache) for share in shares], notes=notes)
        return {i: c for share, charts in zip(shares, done) for i, c in zip(share, charts)}
    return {i: chart_instance(v, f, settings.cache) for i, (v, f) in jobs.items()}


def _chart_share(meshes: list, cache_dir: str | None) -> list:
    """chart_instance of each (vertices, faces) in turn (one worker process's share)."""
    return [chart_instance(v, f, cache_dir) for v, f in meshes]


def _inputs(scene: Scene, settings: Settings, baked: np.ndarray, density: np.ndarray, two_step: bool,
            notes: list | None) -> list:
    """(add_uv_mesh or add_mesh, its arguments) per lightmapped instance: its charts (two steps) or
    its mesh, recentred and scaled by the scene's diagonal, grown by density (p,) (density_scale)."""
    centre, diag = scene.bounds.mean(0), scene.diagonal
    inputs = []
    if two_step:
        charted = _chart_all(scene, settings, baked, notes)
        for i in np.flatnonzero(baked):
            _, faces, uv = charted[int(i)]
            verts, _ = _instance_vertices(scene, i)
            d = float(np.linalg.norm(verts.max(0) - verts.min(0))) or 1.0
            d *= density[i]  # the charts of a mesh `density` times as large
            inputs.append(("add_uv_mesh", (np.ascontiguousarray(uv.astype(np.float64) * (d / diag), np.float32),
                                           np.ascontiguousarray(faces, np.uint32))))
    else:
        for i in np.flatnonzero(baked):
            verts, faces = _instance_vertices(scene, i)
            if density[i] != 1.0:  # the mesh grown about its own middle: density[i] times the texels a metre
                verts = (verts - verts.mean(0)) * density[i] + verts.mean(0)
            # xatlas works in float32 with epsilons in absolute units: recentre and scale to a unit
            # diagonal, so that a scene at 1 mm, at 10 km or 100 km from the origin charts the same.
            inputs.append(("add_mesh", chart_input((verts - centre) / diag, faces)))
    return inputs


def _xatlas(scene: Scene, settings: Settings, notes: list | None = None) -> Atlas:
    """One xatlas pass over every instance; or, with --cache and TWO_STEP_TRIANGLES or more, two
    steps: each instance charted on its own (in parallel processes) and cached by its content,
    then all the charts, scaled to world units, packed into the scene's atlases. xatlas already
    charts the meshes of one pass on all cores, so the two steps pay only where the cache holds
    the charts (benchmarks/unwrap.py: 8 tori of 8k triangles, one pass 3.6 s, two steps 4.2 s
    cold and 0.39 s warm, also when the meshes moved: the key is the mesh in its own frame)."""
    inst = scene.instances
    diag = scene.diagonal
    baked = _lightmapped(scene)
    density = density_scale(scene)  # (p,) a node's `scale`: its share of the atlas goes by area x scale^2
    two_step = bool(settings.cache) and int(inst.triangle_count[baked].sum()) >= TWO_STEP_TRIANGLES
    inputs = _inputs(scene, settings, baked, density, two_step, notes)
    if two_step and settings.join_creases and notes is not None:
        notes.append(f"unwrap: --join-creases is not applied: with --cache a scene of {TWO_STEP_TRIANGLES} or more "
                     "triangles is charted mesh by mesh, and those charts carry no 3D edges to join")
    holder = []  # the one xatlas.Atlas alive
    uv_meshes = [two_step]  # the inputs are charts (add_uv_mesh), not meshes

    def repack():
        """The atlas to pack next. Meshes: the same one (generate() packs it again). UV meshes
        (two steps): a new one, the old one destroyed first, for a second generate() on UV
        meshes packs their charts wrongly (347 x 925 for the 84 x 74 of the first, xatlas
        asserting negative texture coordinates). One xatlas.Atlas is alive at a time: with
        several, packing crashed (SIGSEGV) and a destructor's join of its threads hung."""
        if holder and not uv_meshes[0]:
            return holder[0]
        holder.clear()  # callers hold no other reference: the old atlas goes now
        a = xatlas.Atlas()
        for method, args in inputs:
            getattr(a, method)(*args)
        holder.append(a)
        return a
    atlas = repack()
    chart_opts = chart_options()
    pack = xatlas.PackOptions()
    pack.padding = xatlas_padding(settings.padding)
    pack.bilinear = False  # the padding holds the footprint (xatlas_padding)
    pack.blockAlign = False
    if settings.texel_size is not None:
        pack.texels_per_unit = diag / settings.texel_size
        # One atlas sized to fit where the charts need well under max_size a side (xatlas would otherwise make every
        # atlas max_size: a 4096 x 4096 image for a few thousand texels); several of max_size where they do not fit.
        rows = np.concatenate([np.arange(inst.first_triangle[i], inst.first_triangle[i] + inst.triangle_count[i])
                               for i in np.flatnonzero(baked)])
        need = (scene.areas[rows] * density[scene.instance[rows]] ** 2).sum() / settings.texel_size ** 2 / 0.5
        pack.resolution = 0 if np.sqrt(need) < 0.8 * settings.max_size else settings.max_size
    else:
        # A first density from the surface's area alone (it fills FIRST_FILL of the atlas); _fit corrects it once
        # from the charts that packing made.
        area = float(sum(scene.areas[inst.first_triangle[i]:inst.first_triangle[i] + inst.triangle_count[i]].sum()
                         * density[i] ** 2 for i in np.flatnonzero(baked))) / diag ** 2
        pack.texels_per_unit = float(settings.resolution * np.sqrt(FIRST_FILL / area)) if area > 0 else 0.0
        pack.resolution = 0 if area > 0 else settings.resolution
    try:
        atlas.generate(chart_opts, pack)
    except Exception as e:  # xatlas raises RuntimeError on meshes it cannot chart
        raise BakeError(STAGE, f"xatlas failed on {len(inst)} primitives ({e})") from None
    charted, floor, n = None, 1.0, settings.resolution
    footprints = None  # the charts packed by their footprints (--packing footprints, the fit to --resolution)
    if (NETS or settings.join_creases) and not uv_meshes[0] and atlas.chart_count > 0:
        # xatlas's charts joined into nets (stages.nets), then packed as UV meshes at the same density
        d = float(pack.texels_per_unit)
        charted = nets.charts_of(atlas, inputs, d)
        if settings.texel_size is None and pack.resolution == 0:
            # the nets' clearance must hold at the fit's density: a floor under its model's first estimate
            model = _model_density(_chart_extents(atlas) / d, pack, d, float(max(atlas.width, atlas.height)) or 1.0, n)
            floor = (model or d * np.sqrt(0.75 / FIRST_FILL)) / d / nets.GROWTH_MARGIN
        atlas = None
        uv_meshes[0] = nets.join(inputs, charted, d, floor)
        atlas = repack()
        atlas.generate(chart_opts, pack)
    if settings.texel_size is not None and pack.resolution == 0 and max(atlas.width, atlas.height) > settings.max_size:
        pack.resolution = settings.max_size  # the estimate was short: atlases of max_size after all
        atlas = None
        atlas = repack()
        atlas.generate(chart_opts, pack)
    elif settings.texel_size is None and pack.resolution == 0:
        if settings.packing == "footprints":  # the charts by their footprints, unless xatlas's fit may be denser
            footprints, surely = _by_footprints(scene, settings, atlas, baked, charted, floor, pack)
            if surely:
                return footprints
        d0, side0 = float(pack.texels_per_unit), float(max(atlas.width, atlas.height))
        if not (FIT_MARGIN ** 2 * n <= side0 <= n or side0 == 0):
            ext = _chart_extents(atlas) / d0
            if not uv_meshes[0]:
                # xatlas charts meshes anew at every generate() (most of its time: 4.5 of 4.9 s on
                # the Sponza-size interior): the charts of this one are packed again as UV meshes
                uv_meshes[0] = nets.join(inputs, nets.charts_of(atlas, inputs, d0, for_merge=False), d0, None)
            atlas = None
            atlas = _fit(repack, chart_opts, pack, n, notes, d0, side0, ext)
            for attempt in range(nets.REFITS + 1 if charted else 0):
                grown = float(atlas.texels_per_unit) / d0
                if floor is None or grown >= floor:
                    break
                # the fit went under the density the nets' clearance was set for: nets again with a
                # lower floor, and after nets.REFITS of those, xatlas's charts as they are
                floor = grown / nets.GROWTH_MARGIN if attempt < nets.REFITS else None
                if floor is None and settings.join_creases and notes is not None:
                    notes.append(f"unwrap: --join-creases is not applied: the fit to --resolution {n} kept landing "
                                 "under the density the nets were made for; the charts stay as xatlas made them")
                nets.join(inputs, charted, d0, floor)
                atlas = None
                atlas = _pack(repack, chart_opts, pack, d0)
                side0, ext = float(max(atlas.width, atlas.height)), _chart_extents(atlas) / d0
                atlas = None
                atlas = _fit(repack, chart_opts, pack, n, notes, d0, side0, ext)
    packed = _collect(scene, atlas, baked, diag, charted)
    if footprints is not None and (packed.count > 1 or footprints.texels_per_metre >= packed.texels_per_metre):
        log.info("unwrap: charts packed by their footprints into %dx%d (%.3g of xatlas's density)", footprints.sizes[0][0],
                 footprints.sizes[0][1], footprints.texels_per_metre / packed.texels_per_metre)
        return footprints
    return packed


def _by_footprints(scene: Scene, settings: Settings, atlas, baked: np.ndarray, charted: list | None, floor: float,
                   pack) -> tuple[Atlas | None, bool]:
    """--packing footprints: xatlas's charts (its first packing, atlas) packed by their footprints
    (stages.packing) into one atlas at the highest density that fits (None where they do not fit
    one, or with nets not at a density their clearance holds at: floor), and whether it is surely
    denser than xatlas's own fit would be: its model's density (which the fit lands within a few %
    of) is well under the footprints' (SURELY_DENSER), or it would need several atlases. Where it is
    not sure, the fit runs and the denser is kept (a few big charts: the Cornell box's walls)."""
    diag, n = scene.diagonal, settings.resolution
    footprints = packing.repacked(_collect(scene, atlas, baked, diag, charted), scene.areas,
                                  scene.instances.first_triangle, n, settings.padding, floor if charted else 0.0,
                                  density_scale(scene)[np.maximum(scene.instance, 0)])
    if footprints is None:
        return None, False
    d = float(pack.texels_per_unit)
    model = _model_density(_chart_extents(atlas) / d, pack, d, float(max(atlas.width, atlas.height)) or 1.0, n)
    surely = model is None or footprints.texels_per_metre * diag >= SURELY_DENSER * model
    if surely:
        log.info("unwrap: charts packed by their footprints into %dx%d (%.3g of xatlas's fit's model density)",
                 footprints.sizes[0][0], footprints.sizes[0][1],
                 footprints.texels_per_metre * diag / model if model else float("inf"))
    return footprints, surely


def _collect(scene: Scene, atlas, baked: np.ndarray, diag: float, charted: list | None = None) -> Atlas:
    """The Atlas of xatlas's last packing: each lightmapped instance's uvs, atlas and chart per
    triangle (xatlas keeps the faces' order), the export's vertices; charted: nets.join's input."""
    inst = scene.instances
    width, height = int(atlas.width), int(atlas.height)
    if width == 0 or height == 0:
        raise BakeError(STAGE, "xatlas made an empty atlas: the scene's triangles are all degenerate?")
    n = scene.triangle_count
    uv = np.zeros((n, 3, 2), np.float32)
    tri_atlas = np.full(n, -1, np.int32)
    tri_chart, before = np.full(n, -1, np.int32), np.full(n, -1, np.int64)
    vmaps, idxs, vuvs = [None] * len(inst), [None] * len(inst), [None] * len(inst)
    chart_base = 0
    for mesh_index, i in enumerate(np.flatnonzero(baked)):
        _, indices, uvs = atlas[mesh_index]  # xatlas's vertices map to chart_input's, not the source's
        a_of_v, c_of_v = atlas.get_mesh_vertex_assignment(mesh_index)
        s, c = inst.first_triangle[i], inst.triangle_count[i]
        if len(indices) != c:
            raise BakeError(STAGE, f"xatlas returned {len(indices)} faces for {inst.names[i]}, which has {c}")
        indices = indices.astype(np.int64)
        uv[s:s + c] = uvs[indices]
        first = indices[:, 0]
        tri_atlas[s:s + c] = a_of_v[first].astype(np.int32)
        # xatlas gives chart indices per mesh; make them unique over the scene.
        charts = c_of_v.astype(np.int64)
        charts = np.where(charts == 0xFFFFFFFF, -1, charts)
        tri_chart[s:s + c] = np.where(charts[first] < 0, -1, charts[first] + chart_base)
        before[s:s + c] = charted[mesh_index][2] if charted else -1  # its charts before the nets
        chart_base += int(charts.max()) + 1 if len(charts) else 0
        # The export's vertices: one per (source vertex, xatlas vertex) of the same faces.
        vmaps[i], idxs[i], vuvs[i], _ = _source_vertices(scene.corner_vertex[s:s + c], indices, uvs)
        # Triangles xatlas left out of every chart (zero area) get a fresh chart id each.
        rows = np.arange(s, s + c)
        orphan = rows[tri_chart[rows] < 0]
        tri_chart[orphan] = chart_base + np.arange(len(orphan))
        chart_base += len(orphan)
        tri_atlas[rows] = np.clip(tri_atlas[rows], 0, max(atlas.atlas_count - 1, 0))
    sizes = np.tile(np.array([[width, height]], np.int32), (max(atlas.atlas_count, 1), 1))
    return Atlas(uv=uv, atlas=tri_atlas, chart=tri_chart, sizes=sizes, vertex_map=vmaps, indices=idxs,
                 vertex_uv=vuvs, reused=np.zeros(len(inst), bool), texels_per_metre=float(atlas.texels_per_unit) / diag,
                 patch_group=tri_chart if charted is None else nets.patch_groups(tri_chart, before))


FIRST_FILL = 0.5  # the first packing's density: the charts' area fills this share of resolution^2
FIT_MARGIN = 0.97  # the corrected density aims at this share of resolution a side
MARGINS_AT_MOST = 0.8  # charts whose margins alone fill more of one atlas than this go into several
# Charts joined into nets (stages.nets) in every unwrap, whatever Settings.join_creases says (benchmarks and tests
# set it). Off by default: a joined crease's texels read both faces' light (docs/design.md, "Packing").
NETS = False
SURELY_DENSER = 1.1  # footprints this much denser than xatlas's fit's model need no fit of xatlas's to compare with
FIT_ROUNDS = 3  # packings of the charts at most after the first (which charts them): the model's, its correction, a last shrink


def xatlas_padding(padding: int) -> int:
    """xatlas's padding for --padding texels between charts' bilinear footprints. xatlas packs each
    chart as the texels its triangles touch grown by its padding on every side, and lets no two
    such images overlap. Bilinear filtering at a chart's edge reads at most one texel beyond the
    texels its triangles touch, so a padding of 1 keeps every chart's footprint off every other
    chart's texels and footprint: that is --padding 0, footprints that touch. Each further 2 of
    --padding is 1 more of xatlas's a side. (xatlas's own `bilinear` footprint at padding 0 left
    8,317 texels of the helmet stand-in read by two charts at 256: bilinear is off, the padding
    holds the footprint.)"""
    return 1 + int(np.ceil(max(int(padding), 0) / 2))


def _chart_extents(atlas) -> np.ndarray:
    """(c, 2) float64: each chart's uv bounding box in texels of the atlas as packed."""
    boxes = []
    for m in range(atlas.mesh_count):
        _, _, uvs = atlas[m]
        _, chart = atlas.get_mesh_vertex_assignment(m)
        chart = chart.astype(np.int64)
        keep = chart != 0xFFFFFFFF
        if not keep.any():
            continue
        px = uvs[keep].astype(np.float64) * np.array([atlas.width, atlas.height], np.float64)
        ids = chart[keep]
        lo = np.full((int(ids.max()) + 1, 2), np.inf)
        hi = np.full((int(ids.max()) + 1, 2), -np.inf)
        np.minimum.at(lo, ids, px)
        np.maximum.at(hi, ids, px)
        live = np.isfinite(lo[:, 0])
        boxes.append(hi[live] - lo[live])
    return np.concatenate(boxes) if boxes else np.zeros((0, 2))


def _fit(repack, chart_opts, pack, n: int, notes: list | None, d0: float, side0: float, ext: np.ndarray):
    """The atlas at the highest density whose side is at most n, packed once or twice more after
    the first packing (at density d0, side0 a side, the charts' extents per unit of density ext
    (c, 2)). Each chart takes its bounding box at density d plus a margin of `c` texels
    (texel-centre alignment, bilinear footprint, padding): the packing's footprint F(d) = sum over
    charts of (w d + c)(h d + c), w and h the chart's extents per unit of density, measured on the
    first packing. The first packing also gives the packer's efficiency, F(d0) over its side
    squared; the density whose F fills that efficiency of (FIT_MARGIN n)^2 is a root of a
    quadratic (_model_density). Where the charts' margins alone exceed it (too many charts for n x
    n at any density), the charts go into several atlases of n x n at the density at which their
    areas would fill one. repack() gives the atlas for each packing (see _xatlas: the charts as UV
    meshes, which xatlas packs without charting again); returns the last."""
    packs, atlas, d, side = 1, None, d0, side0
    for r in range(FIT_ROUNDS):
        if r < 2:  # the model, with the efficiency of the last packing
            d = _model_density(ext, pack, d, side, n)
            if d is None:
                atlas = None  # too many charts for one atlas at any density
                break
        else:  # still over: the side shrinks at least as fast as the density
            d *= min((FIT_MARGIN * n / side) ** 2, 0.95)
        atlas = None
        atlas = _pack(repack, chart_opts, pack, d)
        packs += 1
        side = float(max(atlas.width, atlas.height))
        if FIT_MARGIN ** 2 * n <= side <= n or (r >= 1 and side <= n):
            break
    if atlas is None or max(atlas.width, atlas.height) > n:
        pack.texels_per_unit, pack.resolution = d0 * np.sqrt(0.75 / FIRST_FILL), n
        atlas = None
        atlas = repack()
        atlas.generate(chart_opts, pack)
        packs += 1
        if notes is not None and atlas.atlas_count > 1:
            notes.append(f"{atlas.atlas_count} atlases of {n}x{n}: the {atlas.chart_count} charts do not fit one at any "
                         "density (each needs a few texels with its padding); a larger --resolution keeps them in one")
    log.info("unwrap: first packing %d a side for a resolution of %d; %d packings in all, %d atlas(es) of %dx%d (%.3g of "
             "its density)", side0, n, packs, atlas.atlas_count, atlas.width, atlas.height, float(atlas.texels_per_unit) / d0)
    return atlas


def _model_density(ext: np.ndarray, pack, density: float, side: float, n: int) -> float | None:
    """_fit's model: the density (texels per unit) whose footprint fills (FIT_MARGIN n)^2 as the
    charts of extents ext (c, 2) per unit of density, packed at density into side texels a side,
    filled side^2; None where their margins alone would fill over MARGINS_AT_MOST of it."""
    c = 1.0 + 2.0 * pack.padding + (2.0 if pack.bilinear else 0.0)  # texel-centre alignment, padding, footprint
    a, b, cc = float((ext[:, 0] * ext[:, 1]).sum()), float(c * ext.sum()), float(len(ext) * c * c)
    target = (a * density ** 2 + b * density + cc) / side ** 2 * (FIT_MARGIN * n) ** 2
    if cc >= MARGINS_AT_MOST * target or a <= 0:
        return None
    return float((-b + np.sqrt(b * b - 4 * a * (cc - target))) / (2 * a))


def _pack(repack, chart_opts, pack, density: float):
    """The atlas repack() gives, packed at density (texels per unit) into one atlas of any size."""
    pack.texels_per_unit, pack.resolution = float(density), 0
    atlas = repack()
    atlas.generate(chart_opts, pack)
    return atlas
