"""The gather rays (part of the gather stage, cast before the solve): stratified cosine-weighted
rays from every texel, in blocks of texels with a random stream each (rays.tracer.map_blocks).
A ray that meets an emitter brings its emission, MIS-weighted against next-event estimation
(stages.direct); one that escapes brings the sky; the patch front each one meets is kept (4 bytes
a ray), so that the indirect light after the solve is a lookup (stages.gather), not a second
cast. Also the helpers every texel ray stage shares: ray origins, blocks and pieces, means.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from lightbake.core.data import Atlas, Patches, Scene, Texels
from lightbake.rays import estimates, kernels
from lightbake.rays.sampling import cosine_directions
from lightbake.rays.tracer import Tracer, block_streams, items_per_block
from lightbake.stages.patches import hit_table, patch_of_hits

BLOCK_RAYS = 1 << 18  # rays in one block of texels (one block a thread at a time, one random stream)


# A block is worked on in pieces of at most PIECE_RAYS rays, so that the passes' arrays (about 200
# bytes a ray) stay within the caches and the allocator's reused memory: a whole block's were
# fresh pages each time, 30,000 page faults and 0.1 s of system time in the Cornell box's gather
# on two threads. The random numbers are drawn for the whole block first, in the order a block in
# one piece draws them, so pieces change no result.
PIECE_RAYS = 1 << 16


MISS = -2


_NO_SKY = np.zeros(3)


def mis_weight(p_this, n_this, p_other, n_other):
    """Balance heuristic weight of a sample from the strategy with pdf p_this, n_this samples."""
    a = n_this * p_this
    b = n_other * p_other
    return np.where(a + b > 0, a / np.maximum(a + b, 1e-300), 0.0)


def pieces(n_rows: int, per_texel: int):
    """(first, last) texel ranges of a block, of at most PIECE_RAYS rays each (at least a texel)."""
    step = max(PIECE_RAYS // max(per_texel, 1), 1)
    return [(a, min(a + step, n_rows)) for a in range(0, n_rows, step)]


def ray_origins(texels: Texels, tracer: Tracer, per_texel: int, rows: np.ndarray, keys: np.ndarray):
    """Origins for `per_texel` rays from each texel in rows: each live slot takes an equal share of
    the rays, in a random order (keys: (len(rows), per_texel) uniform numbers) so that slot and
    direction stratum are independent (kernels.ray_origins). Returns texel (m,), lifted origin,
    shading and geometric normals (m, 3)."""
    m = len(rows) * per_texel
    texel = np.empty(m, np.int64)
    origin, ns, ng = np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 3))
    kernels.ray_origins(np.ascontiguousarray(rows, np.int64), per_texel, keys,
                        texels.sample_triangle, texels.sample_position, texels.sample_normal,
                        tracer.geometric_normals, float(tracer.offset), texel, origin, ns, ng)
    return texel, origin, ns, ng


def cosine_rays(texels: Texels, tracer: Tracer, per_texel: int, rows: np.ndarray, keys: np.ndarray,
                 jitter: np.ndarray):
    """Stratified cosine-weighted rays, `per_texel` strata a texel, from ray_origins' origins,
    mirrored above the geometric surface where the shading normal tilts them under it, in one
    compiled pass (kernels.gather_rays): origin, ns, d (m, 3) float64, and the same rays in
    Embree's frame, (origins, directions) (m, 3) float32, for Tracer.intersect's `local`. keys
    (len(rows), per_texel) and jitter (m, 2): uniform numbers (ray_origins' keys, the strata's
    jitter)."""
    origin, ns, _, d, local = cosine_rays_with_normals(texels, tracer, per_texel, rows, keys, jitter)
    return origin, ns, d, local


def cosine_rays_with_normals(texels: Texels, tracer: Tracer, per_texel: int, rows: np.ndarray, keys: np.ndarray,
                             jitter: np.ndarray):
    """cosine_rays, and the geometric normal at each origin: origin, ns, ng, d, local. The rays'
    density is kernels.mirrored_cosine / pi (of ns, ng), which the MIS weights use."""
    m = len(rows) * per_texel
    origin, ns, ng, d = np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 3))
    o_local, d_local = np.empty((m, 3), np.float32), np.empty((m, 3), np.float32)
    kernels.gather_rays_with_normals(np.ascontiguousarray(rows, np.int64), per_texel, keys, jitter,
                                     texels.sample_triangle, texels.sample_position, texels.sample_normal,
                                     tracer.geometric_normals, float(tracer.offset), tracer.centre, float(tracer.scale),
                                     origin, ns, ng, d, o_local, d_local)
    return origin, ns, ng, d, (o_local, d_local)


def _blocks(texels: Texels, per_texel: int):
    """Runs of valid texels of at most BLOCK_RAYS rays, at least 1024 texels each, in at least 8
    blocks where there are that many texels (two threads finish within about a block of each
    other). The split depends on the texels and rays alone, not on the thread count."""
    rows = np.flatnonzero(texels.valid)
    step = texels_per_block(len(rows), per_texel)
    for s in range(0, len(rows), step):
        yield rows[s:s + step]


def texels_per_block(t: int, per_texel: int) -> int:
    """Texels in one block of `per_texel` rays each (see _blocks)."""
    return items_per_block(t, per_texel, BLOCK_RAYS, 1024)


def texel_streams(texels: Texels, per_texel: int, rng: np.random.Generator) -> list:
    """The valid texels in blocks (_blocks), each with a random stream of its own (block_streams)."""
    return block_streams(list(_blocks(texels, per_texel)), rng)


SECOND_RAYS = 16  # cosine rays from a gather ray's first hit in a gap or across a gap's edge


@dataclass(frozen=True)
class SecondBounce:
    """The light at gather rays' first hits where one patch's radiosity is too coarse: in a gap, or
    on a texel across a gap's edge (Texels.covered, .mixed), where the light falls off within a
    gap's height of its opening, well inside a texel. Hit k of them is a row: albedo (k, 3) there;
    light (k, 3) the mean over SECOND_RAYS cosine rays from the hit of what the solve does not
    change (the emission they meet, the sky); patch (k, SECOND_RAYS) int32 the patch each meets
    (-1: none), whose reflected radiosity the final gather adds (`reflected`). In Direct.hits,
    such a hit is q + its row (q patches). With emissive materials kept apart (--relightable),
    light is light_rest (the sky, emitters not kept apart) plus each kept-apart material's unit
    light_apart[m] times its emission (`relit`), and a basis of the relit bake takes its own part
    (`basis`)."""

    albedo: np.ndarray
    light: np.ndarray
    patch: np.ndarray
    light_rest: np.ndarray | None = None
    light_apart: tuple = ()

    def __len__(self):
        return len(self.albedo)

    def reflected(self, patch_reflected: np.ndarray) -> np.ndarray:
        """(k, 3) reflected radiosity at the hits, given the patches' (q, 3)."""
        met = self.patch >= 0
        arriving = np.where(met[..., None], patch_reflected[np.maximum(self.patch, 0)], 0.0).mean(1)
        return self.albedo * (self.light + arriving)

    def relit(self, emission: np.ndarray, apart) -> "SecondBounce":
        """The light for the emissions (materials' (n, 3)) of the materials kept apart."""
        if self.light_rest is None:
            return self
        light = self.light_rest
        for m, unit in zip(apart, self.light_apart):
            light = light + unit * emission[m][None, :]
        return dataclasses.replace(self, light=light)

    def basis(self, b: int, punctual: int) -> "SecondBounce":
        """The part of basis b of the relit bake (stages.relight: the rest, then `punctual` lights,
        then each emissive material kept apart): its light alone."""
        rest = self.light if self.light_rest is None else self.light_rest
        light = rest if b == 0 else np.zeros_like(rest) if b <= punctual else self.light_apart[b - punctual - 1]
        return dataclasses.replace(self, light=light)

    @staticmethod
    def concatenate(parts: list) -> "SecondBounce":
        def cat(xs):
            return np.concatenate(xs).reshape(-1, 3)
        apart = tuple(cat([p.light_apart[k] for p in parts]) for k in range(len(parts[0].light_apart)))
        return SecondBounce(albedo=cat([p.albedo for p in parts]), light=cat([p.light for p in parts]),
                            patch=np.concatenate([p.patch for p in parts]).reshape(-1, SECOND_RAYS).astype(np.int32),
                            light_rest=None if parts[0].light_rest is None else cat([p.light_rest for p in parts]),
                            light_apart=apart)


def _sensitive(patches: Patches, texels: Texels) -> np.ndarray:
    """(q,) bool: the patches of texel rows in a gap or across a gap's edge."""
    out = np.zeros(len(patches), bool)
    if texels.covered is not None:
        out[patches.texel_patch[texels.covered | texels.mixed]] = True
    return out


def _second_bounce(scene, texels, patches, atlas, tracer, lights, pixels, points, tri, j, rng, stream,
                   groups) -> SecondBounce:
    """SECOND_RAYS cosine rays from each first hit (points (k, 3) on triangles tri, met from their
    front, in patches j): see SecondBounce."""
    k = len(points)
    n = tracer.geometric_normals[tri]
    u = rng.random((k * SECOND_RAYS, 2))
    normals = np.repeat(n, SECOND_RAYS, 0)
    d = cosine_directions(normals, u[:, 0], u[:, 1])
    origin = tracer.lift(np.repeat(points, SECOND_RAYS, 0), normals)
    tri2, u2, v2, dist, front = tracer.intersect(origin, d, stream=stream)
    met = patch_of_hits(patches, texels, atlas, tri2, u2, v2, tracer, (origin, d, dist), pixels)
    met = np.where(front, met, -1)
    light = np.zeros((len(d), 3))
    of = np.zeros(len(d), np.int64)  # the group of emitters a ray's light belongs to (0: the rest)
    hit = np.flatnonzero(tri2 >= 0)
    if lights.total > 0 and len(hit):
        b = lights.base[tri2[hit]]
        lit = hit[(lights.power[b] > 0) & (front[hit] | lights.double_sided[b])]
        if len(lit):
            bary = np.stack([1 - u2[lit] - v2[lit], u2[lit], v2[lit]], 1).astype(np.float64)
            light[lit] = lights.emission(tri2[lit], bary)
            if groups > 1:
                of[lit] = lights.group[tri2[lit]]
    miss = np.flatnonzero(tri2 < 0)
    if len(miss):
        light[miss] = scene.environment.radiance(d[miss]) if scene.environment is not None else scene.sky
    patch = met.reshape(k, SECOND_RAYS).astype(np.int32)
    if groups == 1:
        return SecondBounce(albedo=patches.albedo[j], light=light.reshape(k, SECOND_RAYS, 3).mean(1), patch=patch)
    per = [np.where((of == g)[:, None], light, 0.0).reshape(k, SECOND_RAYS, 3).mean(1) for g in range(groups)]
    return SecondBounce(albedo=patches.albedo[j], light=per[0], patch=patch, light_rest=per[0],
                        light_apart=tuple(per[1:]))


SUB = 16  # a direction's place in its stratum, kept to 1/SUB of the stratum a side (Strata: 4 bits each way)


def is_square(n: int) -> bool:
    """Whether n rays a texel are stratified on a sqrt(n) x sqrt(n) grid (kernels._strata)."""
    side = int(round(np.sqrt(n)))
    return n > 0 and side * side == n


def first_codes(jitter: np.ndarray) -> np.ndarray:
    """(m,) uint8: where each ray of a pass on a square grid lies in its stratum (jitter (m, 2), the
    strata's jitter as kernels.gather_rays takes it): qx | qy << 4, q = floor(SUB j)."""
    q = np.minimum((jitter * SUB).astype(np.int64), SUB - 1)
    return (q[:, 0] | (q[:, 1] << 4)).astype(np.uint8)


@dataclass(frozen=True)
class Strata:
    """The gather directions that texels have so far, as strata of [0,1)^2 (cosine_dir's (u1, u2)):
    each texel of rows (m,) int64, sorted, has n = gx * gy rays, one in each cell of a gx x gy grid
    (gx cells along u1); codes (m, n) uint8 say where in its cell (row-major, k = cy gx + cx) each
    lies, to 1/SUB of the cell a side: qx | qy << 4 (first_codes). A first pass of n = side^2 rays
    is such a grid (kernels._strata, ray k in cell k). A refining pass (`complement`) puts a ray in
    the half of each cell (halved along u1 where gx = gy, else along u2) that its ray is not in,
    uniform there: the union is then one ray uniform in each cell of the grid with that axis
    doubled, the stratified sample of 2n rays (`refined`), where an independent second pass would
    be two stratified samples of n. Each ray of the refining pass is, over the first's
    randomness, uniform in its cell (the first's ray is in either half with probability 1/2), so
    the pass alone is an unbiased stratified estimate as the first is; its mean is negatively
    correlated with the first's (per cell, cov = -(mean_A - mean_B)^2 / 4 of the halves' means),
    so that the union's variance is at most the passes' independent sum. Each axis is halved at
    most log2(SUB) = 4 times (adaptive.MAX_FACTOR = 16 takes 4 rounds: 2 halvings an axis)."""

    rows: np.ndarray
    codes: np.ndarray
    gx: int
    gy: int

    @staticmethod
    def first(rows: np.ndarray, codes: np.ndarray) -> "Strata":
        """A first pass's strata: codes (m, n) of a square n, in ray order (cells_out of gather_rays_cast)."""
        side = int(round(np.sqrt(codes.shape[1])))
        return Strata(rows=np.asarray(rows, np.int64), codes=np.ascontiguousarray(codes, np.uint8), gx=side, gy=side)

    @property
    def rays(self) -> int:
        return self.gx * self.gy

    def select(self, rows: np.ndarray) -> "Strata":
        """The strata of rows (a subset of self.rows), sorted."""
        rows = np.sort(np.asarray(rows, np.int64))
        return Strata(rows=rows, codes=self.codes[np.searchsorted(self.rows, rows)], gx=self.gx, gy=self.gy)

    def complement(self, rows: np.ndarray, uniform: np.ndarray):
        """A refining pass's n directions for each texel of rows (in self.rows), uniform numbers
        (len(rows) n, 2): ray k in the other half of cell k. Returns its points (len(rows) n, 2)
        in [0,1)^2, ray k of a texel in cell k, and each one's code in its cell, (len(rows), n) uint8."""
        n = self.rays
        q = self.codes[np.searchsorted(self.rows, np.asarray(rows, np.int64))].astype(np.int64)
        k = np.arange(n)
        cell = np.stack([k % self.gx, k // self.gx], 1)  # (n, 2)
        size = np.array([self.gx, self.gy], np.float64)
        a = 0 if self.gx == self.gy else 1  # the axis halved
        pos = np.stack([q & (SUB - 1), q >> 4], -1)  # (b, n, 2) in 1/SUB of the cell
        other = 1 - (pos[..., a] >= SUB // 2)  # the half the cell's ray is not in
        u = uniform.reshape(len(q), n, 2)
        frac = u.copy()  # the new ray's place in its cell
        frac[..., a] = (other + u[..., a]) / 2
        points = (cell[None] + frac) / size
        # rounding can put a point on its cell's far edge: keep it inside (the codes below say where it is)
        points = np.minimum(points, np.nextafter((cell[None] + 1) / size, 0))
        new = np.minimum(((points * size - cell[None]) * SUB).astype(np.int64), SUB - 1)
        codes = (new[..., 0] | (new[..., 1] << 4)).astype(np.uint8)
        return points.reshape(-1, 2), codes

    def refined(self, rows: np.ndarray, codes: np.ndarray) -> "Strata":
        """The union of self's rays and a refining pass's (codes (len(rows), n), `complement`'s) for
        rows: one ray in each cell of the grid with the axis doubled, 2n rays a texel."""
        rows = np.asarray(rows, np.int64)
        old = self.codes[np.searchsorted(self.rows, rows)].astype(np.int64)
        a = 0 if self.gx == self.gy else 1
        gx, gy = (2 * self.gx, self.gy) if a == 0 else (self.gx, 2 * self.gy)
        k = np.arange(self.rays)
        cx, cy = k % self.gx, k // self.gx
        out = np.empty((len(rows), gx * gy), np.uint8)
        for c in (old, codes.astype(np.int64)):
            pos = [c & (SUB - 1), c >> 4]
            half = pos[a] >> 3  # 0 or 1: the half of the old cell, a cell of the new grid
            pos[a] = (pos[a] << 1) & (SUB - 1)  # its place in that cell
            x, y = (2 * cx + half, np.broadcast_to(cy, half.shape)) if a == 0 else (np.broadcast_to(cx, half.shape), 2 * cy + half)
            np.put_along_axis(out, y * gx + x, (pos[0] | (pos[1] << 4)).astype(np.uint8), 1)
        order = np.argsort(rows, kind="stable")
        return Strata(rows=rows[order], codes=out[order], gx=gx, gy=gy)


def gather_rays_cast(scene: Scene, texels: Texels, patches: Patches, atlas: Atlas, tracer: Tracer,
                     lights, emitter_samples: int, rays: int, rng: np.random.Generator,
                     group: np.ndarray | None = None, groups: int = 1, second: bool = True, compact: bool = False,
                     strata: Strata | None = None, cells_out: np.ndarray | None = None):
    """Cosine-weighted gather rays, `rays` a texel, MIS-weighted against `emitter_samples` next-event
    samples of `lights` (a stages.direct.EmitterSampler): the MIS-weighted emission they hit (mean, variance of the mean:
    lists over the `groups` groups of emitters, (t, 3) each) and the patch each one meets (t, rays)
    int32. group: (n,) int, the group of each emissive triangle (EmitterSampler.merged), None for
    one group; the sky and environment count in group 0. second: a first hit in a gap or across a
    gap's edge, seen from a texel outside the gaps, takes the light of a second bounce
    (SecondBounce, returned; its hits coded q + row in the hits), not its patch's. compact: the hits
    of the valid texels alone, (valid, rays) in row order, not (t, rays). strata: a refining pass
    (Strata.complement) of the texels' directions so far (strata.rays == rays, every valid texel
    in strata.rows); else the rays are a stratified pass of their own. cells_out: (t, rays) uint8
    (compact: (valid, rays)) filled with each ray's code in its stratum (first_codes, or
    complement's), for a square count or a refining pass (Strata.first, Strata.refined)."""
    t = len(texels)
    q = len(patches)
    mean = [np.zeros((t, 3)) for _ in range(groups)]
    var = [np.zeros((t, 3)) for _ in range(groups)]
    valid_rows = np.flatnonzero(texels.valid)
    hits = np.full((len(valid_rows) if compact else t, rays), -1, np.int32)
    sky = np.asarray(scene.sky, np.float64)
    env = scene.environment
    if rays == 0:
        return mean, var, hits, 0, None
    pixels = hit_table(patches, texels)
    sensitive = _sensitive(patches, texels) if second else np.zeros(q, bool)
    # From a texel in a gap, a first hit in the gap takes its patch's light: gap texels are patches of
    # one texel, and no one sees them (the second bounce is for the light the room sees leave a gap).
    open_row = np.ones(t, bool) if texels.covered is None else ~texels.covered

    def block(item):
        # A closure over the stage's arrays alone (Tracer._map_on_cluster sends each to a cluster's
        # workers once): the pieces are worked on inline.
        rows, rng = item
        keys = rng.random((len(rows), rays))
        jitter = rng.random((len(rows) * rays, 2))
        stream = rng.integers(1 << 62)
        points, codes = strata.complement(rows, jitter) if strata is not None else (None, None)
        if codes is None and cells_out is not None:
            codes = first_codes(jitter).reshape(len(rows), rays)
        gm, gv = np.empty((groups, len(rows), 3)), np.empty((groups, len(rows), 3))
        met = np.empty((len(rows), rays), np.int32)
        pairs = np.zeros((groups, len(rows), rays // 2, 3)) if rays % 2 == 0 else None  # PairSums' differences
        firsts = []  # the first hits on sensitive patches: (flat ray index in the block, point, triangle)
        for a, b in pieces(len(rows), rays):
            if points is None:
                origin, ns, ng, d, local = cosine_rays_with_normals(texels, tracer, rays, rows[a:b], keys[a:b],
                                                                   jitter[a * rays:b * rays])
            else:  # the refining pass's points: the same origins, directions from the points themselves
                _, origin, ns, ng = ray_origins(texels, tracer, rays, rows[a:b], keys[a:b])
                d, local = np.empty_like(ns), None
                kernels.cosine_rays(ns, ng, np.ascontiguousarray(points[a * rays:b * rays]), 1, d)
            tri, uu, vv, dist, front = tracer.intersect(origin, d, stream=stream, local=local, first=a * rays)
            j = patch_of_hits(patches, texels, atlas, tri, uu, vv, tracer, (origin, d, dist), pixels)
            m = len(d)
            h, weight, contrib = np.empty(m, np.int32), np.empty(m), np.empty((m, 3))
            kernels.gather_hits_shaded(tri, front, dist, j, ns, ng, d, lights.base, lights.power, lights.double_sided,
                                lights.areas, lights.total, tracer.geometric_normals, lights.le, rays, emitter_samples,
                                sky if env is None else _NO_SKY, MISS, h, weight, contrib)
            if lights.surface is not None:  # textured emission: Le at the hit point, not the triangle's mean
                k = np.flatnonzero(weight > 0)
                hit_bary = np.stack([1 - uu[k] - vv[k], uu[k], vv[k]], 1).astype(np.float64)
                contrib[k] = lights.emission(tri[k], hit_bary) * weight[k, None]
            # The sky is direct light (it feeds the solver's source, so it bounces): a ray that
            # escapes takes its radiance; an environment map's radiance is MIS-weighted against its
            # next-event samples.
            if env is not None and env.total > 0:
                _add_environment(env, tri, ns, ng, d, rays, emitter_samples, contrib)
            if group is None:
                of = np.zeros(m, np.int64)
            else:  # a miss brought the sky: the rest's
                of = np.where(tri >= 0, group[np.maximum(tri, 0)], 0).astype(np.int64)
            pm, pv = np.empty((groups, b - a, 3)), np.empty((groups, b - a, 3))
            estimates.grouped_mean_and_var(np.ascontiguousarray(contrib, np.float64), of, rays, pm, pv)
            if pairs is not None:
                for g in range(groups):
                    cg = (contrib if groups == 1 else np.where((of == g)[:, None], contrib, 0.0)).reshape(b - a, rays, 3)
                    pairs[g, a:b] = cg[:, 1::2] - cg[:, 0::2]
            gm[:, a:b], gv[:, a:b], met[a:b] = pm, pv, h.reshape(b - a, rays)
            s = np.flatnonzero(h >= 0)
            s = s[sensitive[h[s]] & open_row[np.repeat(rows[a:b], rays)[s]]]
            if len(s):
                firsts.append((a * rays + s, origin[s] + d[s] * dist[s, None], tri[s], h[s]))
        bounce = None
        if firsts:  # after every piece, so that the pieces change no number drawn
            at = np.concatenate([f[0] for f in firsts])
            bounce = _second_bounce(scene, texels, patches, atlas, tracer, lights, pixels,
                                    np.concatenate([f[1] for f in firsts]), np.concatenate([f[2] for f in firsts]),
                                    np.concatenate([f[3] for f in firsts]), rng, stream + 1, groups)
            flat = met.reshape(-1)
            flat[at] = q + np.arange(len(at), dtype=np.int32)  # rows of this block's bounce, offset below
        return rows, list(zip(gm, gv)), met, bounce, pairs, codes

    cast = 0
    bounces, rows_so_far = [], 0
    streams = texel_streams(texels, rays, rng)
    sums = [PairSums(patches, texels, rays) for _ in range(groups)] if rays % 2 == 0 else None
    for rows, mv, h, bounce, pairs, codes in tracer.map_blocks(block, streams, [len(b) * rays for b, _ in streams]):
        if cells_out is not None and codes is not None:
            cells_out[np.searchsorted(valid_rows, rows) if compact else rows] = codes
        for k, (m, v) in enumerate(mv):
            mean[k][rows], var[k][rows] = m, v
            if sums is not None:
                sums[k].add(rows, pairs[k])
        if bounce is not None:
            h = np.where(h >= q, h + rows_so_far, h)
            rows_so_far += len(bounce)
            bounces.append(bounce)
            cast += len(bounce) * SECOND_RAYS
        hits[np.searchsorted(valid_rows, rows) if compact else rows] = h
        cast += h.size
    if sums is not None:
        var = [sums[k].variance(var[k]) for k in range(groups)]
    return mean, var, hits, cast, SecondBounce.concatenate(bounces) if bounces else None


def _add_environment(env, tri: np.ndarray, ns: np.ndarray, ng: np.ndarray, d: np.ndarray, rays: int,
                     emitter_samples: int, contrib: np.ndarray) -> None:
    """The gather rays that escape (tri < 0) add the environment map's radiance in direction d,
    MIS-weighted against its next-event samples, to contrib (m, 3) in place."""
    miss = np.flatnonzero(tri < 0)
    if len(miss):
        cos_r = np.empty(len(miss))
        kernels.mirrored_cosines(ns[miss], ng[miss], d[miss], cos_r)
        cos_r = np.maximum(cos_r, 1e-12)
        radiance, pdf = env.radiance_and_pdf(d[miss])
        contrib[miss] += radiance * mis_weight(cos_r / np.pi, rays, pdf, emitter_samples)[:, None]


class PairSums:
    """Collapsed strata with the strata's differences taken out over a patch. A texel's variance
    by collapsed strata (estimates.mean_and_pair_var) is sum_p d_p^2 / n^2 over its n / 2 pairs of
    neighbouring strata, d_p = x_2p+1 - x_2p, and E[d_p^2] = var_2p + var_2p+1 + delta_p^2: the
    pair's mean difference delta_p is counted as variance. Where the integrand steps across a
    stratum (an emitter's edge seen by the gather rays), delta_p is the size of the step: on the
    floor under an emitting disk the gather's variances were 1.5x the squared errors (coverage
    0.972 for 95% intervals). The texels of one patch (4 x 4 at the default) cast their rays on
    the same strata from points a few millimetres apart, so they see the same delta_p: over a
    patch's texels (weights w_i, their area), sum_i w_i (d_ip - dbar_p)^2 has expectation
    (W - sum_i w_i^2 / W) (var_2p + var_2p+1), dbar_p the weighted mean, W = sum_i w_i, so the
    patch's pooled variance (the mean of its texels', gather.pool_variance's) is
    sum_p sum_i w_i (d_ip - dbar_p)^2 / ((W - sum w^2 / W) n^2), with delta_p gone. Patches of
    one texel (or none) keep the texel's own collapsed strata. `add` the blocks' differences
    (only the texels added count, those valid in `texels`), then `variance` (t, 3): each texel
    added given its patch's figure."""

    def __init__(self, patches: Patches, texels: Texels, rays: int):
        q = len(patches)
        self.patch = patches.texel_patch
        self.w = np.where(texels.valid, texels.area, 0.0).astype(np.float64)
        self.added = np.zeros(len(texels), bool)
        self.rays = rays
        self.sum = np.zeros((q, rays // 2, 3))  # sum_i w_i d_ip
        self.W = np.zeros(q)
        self.W2 = np.zeros(q)

    def add(self, rows: np.ndarray, pairs: np.ndarray) -> None:
        """rows (b,) the texels of a block; pairs (b, n / 2, 3) their pairs' differences."""
        rows = np.asarray(rows, np.int64)
        keep = self.w[rows] > 0
        if not keep.all():
            rows, pairs = rows[keep], pairs[keep]
        import scipy.sparse as sp
        w = self.w[rows]
        q = len(self.W)
        # a sparse (patches x rows) sum: np.add.at took 0.3 s for 88,000 texels of 64 rays
        into = sp.csr_matrix((w, (self.patch[rows], np.arange(len(rows)))), shape=(q, len(rows)))
        self.sum += np.asarray(into @ pairs.reshape(len(rows), -1)).reshape(self.sum.shape)
        self.W += np.bincount(self.patch[rows], weights=w, minlength=q)
        self.W2 += np.bincount(self.patch[rows], weights=w * w, minlength=q)
        self.added[rows] = True

    def variance(self, own: np.ndarray) -> np.ndarray:
        """(t, 3): each valid texel's patch's variance of the mean (above) from the texels' own
        collapsed-strata variances own (t, 3) (their n^2 own = sum_p d_ip^2)."""
        n2 = float(self.rays) ** 2
        q = len(self.W)
        w = np.where(self.added, self.w, 0.0)
        total = np.stack([np.bincount(self.patch, weights=w * own[:, c] * n2, minlength=q) for c in range(3)], 1)
        W = np.where(self.W > 0, self.W, 1.0)
        between = (self.sum ** 2).sum(1) / W[:, None]
        dof = self.W - self.W2 / W
        ok = dof > 1e-12 * np.maximum(self.W, 1e-300)
        patch_var = np.maximum(total - between, 0.0) / np.where(ok, dof, 1.0)[:, None] / n2
        out = np.where((self.added & ok[self.patch])[:, None], patch_var[self.patch], own)
        return out


def mean_var(contrib, per):
    """Per-texel mean and variance of the mean of `per` consecutive samples (rows of contrib)."""
    b = len(contrib) // per
    mean, var = np.empty((b, 3)), np.empty((b, 3))
    estimates.mean_and_var_of_mean(np.ascontiguousarray(contrib, np.float64), per, mean, var)
    return mean, var
