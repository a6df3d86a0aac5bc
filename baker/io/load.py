"""Stage load: a scene file -> Scene (world-space triangles, materials, lights, cameras).

glTF 2.0 (.gltf with external or data: buffers, .glb) is read through pygltflib, with every
accessor bounds-checked before it is viewed (io.gltf_file, io.gltf_accessors). OBJ (with MTL) and
PLY are read by trimesh and turned (OBJ after objcheck has checked it line by line) into an
in-memory glTF document first (io.trimesh_files), so that every later stage, the export included,
sees one kind of source.

Albedo is the diffuse reflectance glTF's metallic-roughness model gives:
baseColorFactor x mean(baseColorTexture, decoded from sRGB) x (1 - metallicFactor). The texture
is averaged over all its pixels (not per patch footprint). Emission is emissiveFactor x
KHR_materials_emissive_strength x mean(emissiveTexture). Punctual light intensities are read as
the file states them (candela, lux: the lightmap is then in the photometric units of emissive
strength, nits), except in files Blender's exporter wrote, whose lights are converted back to
Blender's units so that the bake is as bright as Cycles (light_convention, README "Units").
"""

from __future__ import annotations

import dataclasses
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pygltflib as gl

from lightbake.core import tolerances
from lightbake.core.data import Instances, Scene
from lightbake.core.errors import InputError
from lightbake.core.lighting_settings import DEFAULT_LIGHT_MODE, NODE_DEFAULTS
from lightbake.io import draco, gltfdoc, objcheck
from lightbake.io.gltf_accessors import Reader, triangles
from lightbake.io.gltf_animation import moving_nodes
from lightbake.io.gltf_file import SUPPORTED_EXTENSIONS, read_gltf
from lightbake.io.gltf_lights import blender_exporter_version, image_based_light, light_convention, read_lights
from lightbake.io.gltf_materials import EMISSIVE, no_lightmap_reason, read_materials, zero_albedo_warnings
from lightbake.io.gltf_nodes import expand_gpu_instances, morph_weights, morphed, moving_reason, walk_nodes
from lightbake.io.gltf_settings import read_lighting_settings
from lightbake.io.trimesh_files import document_from_trimesh

log = logging.getLogger(__name__)
STAGE = "load"


def load(path: str | os.PathLike, light_units: str = "auto", animated: str = "static", object_rules=(),
         light_mode: str = DEFAULT_LIGHT_MODE) -> Scene:
    """Read a .glb, .gltf, .obj or .ply file into a Scene. light_units: see light_convention;
    animated: static (what node animations move is baked at the stored pose) or skip (left out);
    object_rules: a --settings file's [[objects]] rules (Settings.object_rules), over the extras;
    light_mode: the mode of a light whose extras say none (Settings.light_mode, --light-mode)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(STAGE, f"{path}: no such file")
    suffix = path.suffix.lower()
    views = 0
    if suffix in (".glb", ".gltf"):
        doc, views = read_gltf(path)
    elif suffix in (".obj", ".ply"):
        if suffix == ".obj":
            objcheck.check_obj(path)
        doc = document_from_trimesh(path)
    else:
        raise InputError(STAGE, f"{path}: unsupported file type {suffix!r} (use .glb, .gltf, .obj or .ply)")
    return scene_from_document(doc, path, light_units, meshopt_views=views, animated=animated, object_rules=object_rules,
                               light_mode=light_mode)


@dataclass
class _Primitive:
    """One primitive placed by one node, read into world space: t triangles.

    positions: (t, 3, 3) float64 metres; normals: (t, 3, 3) float64 world shading normals, not yet
    unit, or None (the geometric normal is used); uv1, uv0: (t, 3, 2) float64, NaN where the
    primitive has none; colour: (t, 3, 4) float64 linear COLOR_0 RGBA or None; faces: (t, 3)
    the source vertex of each corner; material: the glTF material index (None: the default);
    label, node, mesh, primitive, vertices (the source's count), world: what Instances keeps."""

    positions: np.ndarray
    normals: np.ndarray | None
    uv1: np.ndarray
    uv0: np.ndarray
    colour: np.ndarray | None
    faces: np.ndarray
    material: int | None
    label: str
    node: int
    mesh: int
    primitive: int
    vertices: int
    world: np.ndarray


def scene_from_document(doc: gl.GLTF2, path: Path, light_units: str = "auto", meshopt_views: int = 0,
                        animated: str = "static", object_rules=(), light_mode: str = DEFAULT_LIGHT_MODE) -> Scene:
    """Flatten a document (buffers merged into one blob) into world-space triangles. meshopt_views:
    how many compressed buffer views the reading decoded (for the report); animated, object_rules, light_mode:
    see load. The lighting settings of issue 29 (io.gltf_settings) go on Scene.lighting; a node
    with static = false is left out here, as a moving mesh is."""
    convention = light_convention(doc, light_units)
    decoded = draco.decode(doc, path)
    reader = Reader(doc, path)
    expand_gpu_instances(doc, path, reader)
    notes = []
    if decoded:
        notes.append({"what": f"Draco compression ({decoded} primitives, {draco.EXTENSION})",
                      "reason": "decoded at load; the output is written uncompressed"})
    if meshopt_views:
        notes.append({"what": f"meshopt compression ({meshopt_views} buffer views)",
                      "reason": "decoded at load; the output is written uncompressed"})
    nodes = list(walk_nodes(doc, path, notes))
    moved = moving_nodes(doc, reader, path)
    notes.extend(_animation_notes(doc, nodes, moved, animated))
    if animated == "skip":
        nodes = [(i, w) for i, w in nodes if i not in moved]
    # after the walk (GPU instances inherit their parent's settings), with the nodes read_lights lists lights in
    lighting, lighting_warnings = read_lighting_settings(doc, path, nodes, list(object_rules), light_mode)
    skipped = notes + [{"what": f"extension {e}", "reason": "not understood by lightbake and not required: "
                "ignored, kept in the output as it was"} for e in (doc.extensionsUsed or []) if e not in SUPPORTED_EXTENSIONS]
    prims = list(_primitives(doc, path, reader, nodes, skipped, lighting.nodes.static))
    if not prims:
        raise InputError(STAGE, f"{path}: the scene has no triangles to bake")
    used_materials = list(dict.fromkeys(q.material for q in prims))  # in order of first use
    positions = np.concatenate([q.positions for q in prims]).astype(np.float64)
    geo, areas, degenerate = _geometric_normals(positions)
    first = np.cumsum([0] + [len(q.faces) for q in prims])[:-1]
    normals = np.concatenate([geo[s:s + len(q.faces)][:, None].repeat(3, 1) if q.normals is None else q.normals
                              for q, s in zip(prims, first)])
    nlen = np.linalg.norm(normals, axis=2, keepdims=True)
    normals = np.where(nlen > 1e-12, normals / np.maximum(nlen, 1e-300), geo[:, None, :])
    mats, notes = read_materials(doc, path, used_materials)
    skipped.extend(notes)
    slot = [used_materials.index(q.material) for q in prims]
    reasons = [no_lightmap_reason(doc, mats, k) for k in slot]  # one material per primitive
    warnings = list(lighting_warnings)
    warnings += zero_albedo_warnings(mats, np.asarray([k for k, r in zip(slot, reasons) if not r], np.int64))
    if all(reasons) and EMISSIVE in reasons:
        # Never refuse a scene for a zero diffuse albedo: bake what is not unlit, and say so.
        warnings.append("every primitive is unlit or has no diffuse albedo (metal or black): the emissive ones are "
                        "baked anyway; their lightmaps are black where the albedo is zero")
        reasons = [None if r == EMISSIVE else r for r in reasons]
    lightmapped = np.array([not r for r in reasons], bool)
    for q, reason in zip(prims, reasons):
        if reason:
            skipped.append({"what": q.label, "reason": f"{reason}: needs no lightmap; not unwrapped, kept as "
                            "it was (it still blocks and emits light)"})
    if not lightmapped.any():
        raise InputError(STAGE, f"{path}: no primitive needs a lightmap: every one is unlit (KHR_materials_unlit)")
    skipped.extend(_light_unit_notes(doc, convention, light_units))
    if degenerate.any():
        skipped.append({"what": f"{int(degenerate.sum())} triangles", "reason": "zero area: kept in the output, "
                        "given no texels and no rays"})
    count = [len(q.faces) for q in prims]
    return Scene(
        positions=positions, normals=normals.astype(np.float32), geometric_normals=geo.astype(np.float32),
        areas=areas, material=np.concatenate([np.full(n, k, np.int32) for n, k in zip(count, slot)]),
        instance=np.concatenate([np.full(n, i, np.int32) for i, n in enumerate(count)]),
        corner_vertex=np.concatenate([q.faces.astype(np.int32) for q in prims]),
        uv1=np.concatenate([q.uv1 for q in prims]).astype(np.float32),
        uv0=np.concatenate([q.uv0 for q in prims]).astype(np.float32),
        materials=mats, lights=_with_ranges(read_lights(doc, nodes, path, convention), lighting),
        instances=Instances(names=[q.label for q in prims], node=np.asarray([q.node for q in prims], np.int32),
                            mesh=np.asarray([q.mesh for q in prims], np.int32),
                            primitive=np.asarray([q.primitive for q in prims], np.int32),
                            first_triangle=np.asarray(first, np.int32), triangle_count=np.asarray(count, np.int32),
                            vertex_count=np.asarray([q.vertices for q in prims], np.int32),
                            world_from_object=np.asarray([q.world for q in prims], np.float64).reshape(-1, 4, 4),
                            lightmapped=lightmapped),
        sky=np.zeros(3), cameras=_cameras(doc, nodes), document=doc, path=str(path), skipped=skipped, warnings=warnings,
        environment=image_based_light(doc, path), lighting=lighting,
        color0=None if all(q.colour is None for q in prims) else np.concatenate(
            [np.ones((len(q.faces), 3, 4)) if q.colour is None else q.colour for q in prims]).astype(np.float32))


def _with_ranges(lights, lighting):
    """The lights with the `range` settings (core.lighting_settings) put in place of their glTF
    range where given; the same Lights where none is."""
    ranges = lighting.lights.range
    given = np.isfinite(ranges)
    if not given.any():
        return lights
    return dataclasses.replace(lights, range=np.where(given, ranges, np.asarray(lights.range, np.float64)))


def _primitives(doc, path: Path, reader: Reader, nodes: list, skipped: list, static: np.ndarray):
    """Every primitive of every visible node's mesh, as a _Primitive; what is left out (moving
    meshes, static = false, points and lines, no triangles, zero scale) is noted in `skipped`.
    static: (nodes,) bool per glTF node (NodeSettings.static)."""
    for node_index, world in nodes:
        node = doc.nodes[node_index]
        if node.mesh is None:
            continue
        if not (0 <= node.mesh < len(doc.meshes)):
            raise InputError(STAGE, f"{path}: /nodes/{node_index}/mesh is {node.mesh}, there are {len(doc.meshes)}")
        mesh = doc.meshes[node.mesh]
        if not static[node_index]:
            skipped.append({"what": f"mesh '{mesh.name or node.mesh}' (node '{node.name or node_index}')",
                            "reason": "static = false (a dynamic object): left out of the bake (it neither casts nor "
                                      "receives baked light; an engine lights it with probes) and kept in the output "
                                      "as it was"})
            continue
        moving = moving_reason(doc, node_index, mesh)
        if moving:
            skipped.append({"what": f"mesh '{mesh.name or node.mesh}' (node '{node.name or node_index}')",
                            "reason": f"{moving}: left out of the bake (it neither casts nor receives baked light) "
                                      "and kept in the output as it was"})
            continue
        weights = morph_weights(doc, path, node_index)
        if weights.any():
            skipped.append({"what": f"morph targets of mesh '{mesh.name or node.mesh}' (node '{node.name or node_index}')",
                            "reason": f"no animation moves them: baked in the shape of their default weights "
                                      f"{[round(float(w), 6) for w in weights]}, as engines show it"})
        for p_index, prim in enumerate(mesh.primitives):
            label = f"mesh '{mesh.name or node.mesh}' primitive {p_index} (node '{node.name or node_index}')"
            read = _primitive(doc, path, reader, prim, f"/meshes/{node.mesh}/primitives/{p_index}", weights, world)
            if isinstance(read, str):
                skipped.append({"what": label, "reason": read})
                continue
            positions, normals, uv1, uv0, colour, faces, vertices = read
            yield _Primitive(positions=positions, normals=normals, uv1=uv1, uv0=uv0, colour=colour, faces=faces,
                             material=prim.material, label=label, node=node_index, mesh=node.mesh, primitive=p_index,
                             vertices=vertices, world=world)


def _primitive(doc, path: Path, reader: Reader, prim, where: str, weights: np.ndarray, world: np.ndarray):
    """A primitive's world-space corners (positions, normals, uv1, uv0, colour, faces, vertex
    count; see _Primitive), or the reason it has nothing to bake."""
    mode = gl.TRIANGLES if prim.mode is None else prim.mode
    if mode not in (gl.TRIANGLES, gl.TRIANGLE_STRIP, gl.TRIANGLE_FAN):
        kind = {0: "points", 1: "lines", 2: "line loop", 3: "line strip"}.get(mode, f"mode {mode}")
        return f"{kind}: nothing to light"
    if prim.attributes.POSITION is None:
        raise InputError(STAGE, f"{path}: {where} has no POSITION")
    pos = reader.accessor(prim.attributes.POSITION, f"{where}/attributes/POSITION")[:, :3]
    pos = morphed(reader, prim, weights, "POSITION", pos, where)
    if not np.all(np.isfinite(pos)):
        bad = int(np.flatnonzero(~np.isfinite(pos).all(1))[0])
        raise InputError(STAGE, f"{path}: {where}/attributes/POSITION vertex {bad} is not finite")
    nv = len(pos)
    _check_counts(doc, path, prim, where, nv)
    if prim.indices is not None:
        idx = reader.accessor(prim.indices, f"{where}/indices")[:, 0]
        if len(idx) and (idx.min() < 0 or idx.max() >= nv):
            raise InputError(STAGE, f"{path}: {where}/indices reach {int(idx.max())}, POSITION has {nv} vertices")
    else:
        idx = np.arange(nv)
    faces = triangles(mode, idx)
    if len(faces) == 0:
        return "no triangles"
    det = np.linalg.det(world[:3, :3])
    if abs(det) < 1e-300:
        return "node transform has zero scale"
    if det < 0:  # a mirroring transform turns the winding around
        faces = faces[:, [0, 2, 1]]
    wp = pos @ world[:3, :3].T + world[:3, 3]
    normal_from_object = np.linalg.inv(world[:3, :3]).T
    wn = None
    if prim.attributes.NORMAL is not None:
        nrm = reader.accessor(prim.attributes.NORMAL, f"{where}/attributes/NORMAL")[:, :3]
        if len(nrm) != nv:
            raise InputError(STAGE, f"{path}: {where}/attributes/NORMAL has {len(nrm)} vertices, POSITION {nv}")
        nrm = morphed(reader, prim, weights, "NORMAL", nrm, where)  # normalised with the others later
        wn = (nrm @ normal_from_object.T)[faces]
    none = np.full((len(faces), 3, 2), np.nan)
    uv1 = none
    if prim.attributes.TEXCOORD_1 is not None:
        uv1 = reader.accessor(prim.attributes.TEXCOORD_1, f"{where}/attributes/TEXCOORD_1")[:, :2]
        uv1 = uv1[faces] if len(uv1) == nv else none
    uv0 = none
    if prim.attributes.TEXCOORD_0 is not None:
        uv0 = reader.accessor(prim.attributes.TEXCOORD_0, f"{where}/attributes/TEXCOORD_0")[:, :2]
        uv0 = morphed(reader, prim, weights, "TEXCOORD_0", uv0, where) if len(uv0) == nv else uv0
        uv0 = uv0[faces] if len(uv0) == nv else none
    colour = None
    if prim.attributes.COLOR_0 is not None:
        col = reader.accessor(prim.attributes.COLOR_0, f"{where}/attributes/COLOR_0")
        if len(col) != nv:
            raise InputError(STAGE, f"{path}: {where}/attributes/COLOR_0 has {len(col)} vertices, POSITION {nv}")
        if col.shape[1] == 3:
            col = np.concatenate([col, np.ones((nv, 1))], 1)
        if not np.all(np.isfinite(col)):
            raise InputError(STAGE, f"{path}: {where}/attributes/COLOR_0 is not finite")
        colour = np.clip(col, 0, None)[faces]
    if prim.material is not None and not (0 <= prim.material < len(doc.materials)):
        raise InputError(STAGE, f"{path}: {where}/material is {prim.material}, there are {len(doc.materials)}")
    return wp[faces], wn, uv1, uv0, colour, faces, nv


def _check_counts(doc, path: Path, prim, where: str, nv: int) -> None:
    """Every attribute (and morph target) has one element per vertex (glTF 3.7.2.1): the export
    copies them all through the unwrap's vertex map."""
    named = list(gltfdoc.attribute_items(prim.attributes))
    for t_index, target in enumerate(prim.targets or []):
        named += [(f"targets/{t_index}/{k}", a) for k, a in gltfdoc.attribute_items(target)]
    for name, acc in named:
        count = doc.accessors[acc].count
        if count != nv:
            raise InputError(STAGE, f"{path}: {where}/{'' if name.startswith('targets') else 'attributes/'}"
                                    f"{name} has {count} elements, POSITION has {nv}")


def _geometric_normals(positions: np.ndarray):
    """Unit geometric normals (n, 3) (0 where degenerate), areas (n,) m^2 and the degenerate
    mask (n,) of triangles (n, 3, 3): a triangle under tolerances.DEGENERATE_AREA of the scene's
    diagonal squared is degenerate."""
    cross = np.cross(positions[:, 1] - positions[:, 0], positions[:, 2] - positions[:, 0])
    twice = np.linalg.norm(cross, axis=1)
    diag = float(np.linalg.norm(positions.reshape(-1, 3).max(0) - positions.reshape(-1, 3).min(0))) or 1.0
    degenerate = twice <= 2 * tolerances.DEGENERATE_AREA * diag * diag
    geo = np.where(degenerate[:, None], 0.0, cross / np.where(degenerate, 1.0, twice)[:, None])
    return geo, 0.5 * twice, degenerate


def _animation_notes(doc, nodes: list, moved: dict, animated: str) -> list:
    """A left_out entry per moving node that places a mesh or a light: what moves it, and at which
    pose it was baked (static) or that it was left out (skip)."""
    out = []
    for i, _ in nodes:
        motion = moved.get(i)
        node = doc.nodes[i]
        light = (node.extensions or {}).get("KHR_lights_punctual")
        if motion is None or (node.mesh is None and not light):
            continue
        what = (f"mesh '{doc.meshes[node.mesh].name or node.mesh}' (node '{node.name or i}')"
                if node.mesh is not None and 0 <= node.mesh < len(doc.meshes) else f"light node '{node.name or i}'")
        if animated == "skip":
            why = ("left out of the bake (--animated skip): it neither casts nor receives baked light, and is kept "
                   "in the output as it was")
        else:
            why = ("baked at the pose the file's nodes store (what shows with no animation playing); its light "
                   "is right only there (--animated skip leaves it out)")
        out.append({"what": what, "reason": f"animated ({motion.describe()}): {why}"})
    return out


def _light_unit_notes(doc, convention: str, light_units: str) -> list:
    """What the report says of how the lights' units were read."""
    if not (doc.extensions or {}).get("KHR_lights_punctual"):
        return []
    if convention != "gltf":
        why = f"--light-units {convention}"
        if light_units == "auto":
            version = blender_exporter_version(doc)
            v = ".".join(map(str, version)) if version else "of unknown version"
            why = (f"Blender's exporter v{v} wrote the file; before v3.4 it wrote Blender's watts unchanged"
                   if convention == "blender-raw" else
                   f"Blender's exporter {'v' if version else ''}{v} wrote the file, in its default mode (Standard) "
                   "since v3.4; --light-units blender-compat or blender-raw for files exported in another mode")
        return [{"what": "light units", "reason": f"read as {convention} ({why}): the intensities are "
                 "converted back to Blender's units (as Cycles shows them; --light-units gltf reads them "
                 "as stated)"}]
    if light_units == "auto":
        generator = (doc.asset.generator or "") if doc.asset else ""
        return [{"what": "light units", "reason": f"read as stated (glTF's candela and lux): the file's "
                 f"generator is {generator!r}, not Blender's exporter. A Blender export that another tool "
                 "rewrote keeps Blender's numbers: --light-units blender-spec reads them as Blender's"}]
    return []


def _cameras(doc, nodes: list) -> list:
    cameras = []
    for i, world in nodes:
        c = doc.nodes[i].camera
        if c is not None and 0 <= c < len(doc.cameras):
            cameras.append({"name": doc.cameras[c].name or doc.nodes[i].name or f"camera{c}", "node": i,
                            "world_from_camera": world})
    return cameras


def changed_objects(scene: Scene) -> list:
    """The report's and `lightbake info`'s `objects`: each glTF node placing a mesh whose lighting
    settings are not the defaults (core.lighting_settings.NodeSettings.changed: its own extras, a
    parent's, or a --settings [[objects]] rule), as {"node": name, "index": glTF node index, and
    each setting that differs: lightmap, static, cast_shadows (bool), scale (float)}, in node
    order. Nodes left out for static = false are listed too (the report's left_out says so)."""
    if scene.lighting is None:
        return []
    nodes = scene.lighting.nodes
    doc = scene.document
    out = []
    for i in np.flatnonzero(nodes.changed()):
        node = doc.nodes[int(i)]
        if node.mesh is None:
            continue
        entry = {"node": node.name or str(int(i)), "index": int(i)}
        for key, default in NODE_DEFAULTS.items():
            value = getattr(nodes, key)[i]
            if value != default:
                entry[key] = float(value) if key == "scale" else bool(value)
        out.append(entry)
    return out


def rules_as_json(rules) -> list:
    """Settings.object_rules for the report's settings: [{"match", "table" (1-based), "source", and
    the rule's keys}]."""
    return [{"match": r.match, "table": r.index + 1, "source": r.source, **r.values} for r in rules]
