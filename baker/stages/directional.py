"""Stage directional (`--directional`): per texel, how the lightmap's irradiance changes when the
shading normal turns away from the surface's own (a normal map), as an L1 term on top of L0, the
lightmap itself:

    E_c(n') / pi = L0_c x max(0, 1 + u_c . (n' - n))      for each colour c of R, G, B

n the vertex (interpolated shading) normal the lightmap was baked with, n' the normal-mapped one,
u_c (3,) in world space, dimensionless; L0 is the lightmap (exact at n' = n, so a flat surface
shows what it showed without the option). ENCODING "sh-l1": a vector per colour (9 numbers a
texel). One vector for the luminance with L0 in colour (MonoSH, a third of the memory) was
measured against rays at normals turned 30 degrees on the Cornell box (benchmarks/directional.py,
medium): error / L0 (worst colour) mean 0.100 with MonoSH, 0.045 per colour, 0.294 with no L1 at
all: where the light from one side is red and from the other green, one direction for all three
is wrong for each. Per colour is what the bake writes.

The vector sums every piece of light's response to the turn: light of E/pi = c arriving from
direction w gives c max(0, w . n') / (w . n) at n' (the cosine law, and the surface itself hiding
what is below it).
- A punctual light's (a single direction at each sub-sample, a shadow ray each) is taken whole,
  c w / (w . n) (`along`): unclamped, it is exact at any angle where that light is the texel's,
  as the shading's max(0, ...) clamps it.
- Everything else (RAYS[quality] stratified cosine-weighted rays a texel from the gather's origins,
  meeting the sky, albedo x the gathered lightmap and emitters, MIS-weighted against next-event
  samples toward emitters and an environment map: stages.incoming) is spread over many directions, and one direction's
  clamp is not the sum's: each piece takes the least-squares fit, over normals n' spread evenly
  over a cone of CONE around n, of c (1 + beta_z (n'_z - 1) + beta_x n'_x) in w's plane
  (tabulated by fit_table over cos(theta) in BINS bins of equal cosine-weighted
  probability, each the mean of the fit over its bin: near the horizon the response grows like
  1 / cos, which a bin mean keeps finite and unbiased for light that is even across the bin).
  The fit is exact for light within 90 degrees - CONE of the normal and for an even sky over the
  hemisphere ((1 + cos t) / 2 at a tilt t); the sum of the pieces' fits is the fit of their sum.
  Measured both ways (benchmarks/directional.py, and the Cycles comparison in
  tests/test_directional.py, before the 3 x 3 mean below): the fit for emitters too, Cornell box
  0.060 (whole: 0.074); whole for a point light, the side-lit Blender scene 0.036 against Cycles
  (fitted: 0.054).
u_c = the pieces' sum for colour c / their E/pi (this pass's own L0, so that its noise cancels in
the ratio), both sums first averaged over the 3 x 3 texels around each that the lightmap shows
in the same visibility region (SMOOTH): on the Cornell box at medium that took the error from
0.060 to 0.045 (high quality without it: 0.043; 5 x 5: 0.043), on the side-lit Blender scene
0.0355 to 0.0353 (its light is a point light's, without noise).

Written per atlas as OUT_lightmapK_dir.exr (nine float channels, CHANNELS: R.x .. B.z, read them
by name) and three 8-bit linear PNGs in the glTF, one a colour with u_c's x, y, z in R, G, B,
u = byte / 255 x scale + bias per channel (io.export; the material's extras.lightbake.directional
names them).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from lightbake.core.colour import LUMINANCE
from lightbake.core.data import Atlas, Patches, Scene, Texels
from lightbake.io.images import dilate
from lightbake.rays import sums
from lightbake.rays.sampling import stratified
from lightbake.rays.tracer import Tracer
from lightbake.stages import lightmap
from lightbake.stages.direct import EmitterSampler, environment_next_event, next_event, punctual_light, punctual_samples
from lightbake.stages.gather_rays import cosine_rays, pieces, texel_streams
from lightbake.stages.incoming import lit_images, radiance

STAGE = "directional"
RAYS = {"draft": 64, "medium": 256, "high": 1024}  # cosine rays a texel
EMITTER_SAMPLES = {"draft": 16, "medium": 64, "high": 256}  # next-event samples a texel, where emitters are
CONE = np.radians(45.0)  # the normals a normal map gives: the fit's cone around the surface's normal
BINS = 1024
SMOOTH = 1  # the sums are averaged over the (2 SMOOTH + 1)^2 texels around each, within its region
ENCODING = "sh-l1"
CHANNELS = ("R.x", "R.y", "R.z", "G.x", "G.y", "G.z", "B.x", "B.y", "B.z")
FORMULA = ("E_c(n')/pi = L0_c * max(0, 1 + dot(u_c, n' - n)) for c in R, G, B; u_c = texel / 255 * scale + bias "
           "of the colour's texture, world space; n the vertex normal, n' the normal-mapped one")


@lru_cache(maxsize=1)
def fit_table() -> np.ndarray:
    """(BINS, 2) (beta_z, beta_x) per bin of cos(theta) (bin k: cos^2 in [k, k + 1) / BINS), each
    the mean over its bin (8-point Gauss-Legendre in cos theta, weight 2 cos) of the least-squares
    fit of max(0, w . n') / (w . n) - 1 by beta_z (n'_z - 1) + beta_x n'_x over 48 x 48 normals
    n' evenly spread (in solid angle) over the cone of half-angle CONE about n = z."""
    grid, sub = 48, 8
    g = (np.arange(grid) + 0.5) / grid
    z = np.repeat(1 - (1 - np.cos(CONE)) * g, grid)
    phi = np.tile(2 * np.pi * g, grid)
    x = np.sqrt(1 - z * z) * np.cos(phi)
    fit = np.linalg.pinv(np.stack([z - 1, x], 1))
    nodes, weights = np.polynomial.legendre.leggauss(sub)
    edges = np.sqrt(np.arange(BINS + 1) / BINS)
    c0, c1 = edges[:-1, None], edges[1:, None]
    c = (c0 + c1) / 2 + (c1 - c0) / 2 * nodes[None]
    w = (c1 - c0) / 2 * weights[None] * 2 * c
    w /= w.sum(1, keepdims=True)
    s = np.sqrt(1 - c * c)
    response = np.zeros((BINS, len(z)))
    for j in range(sub):
        response += w[:, j, None] * np.maximum(0, c[:, j, None] * z[None] + s[:, j, None] * x[None]) / c[:, j, None]
    return (response - 1) @ fit.T


def along(ns: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(m, 3) d / (d . n): the response of light from one direction to the turn, unclamped (the
    shading formula's max(0, ...) clamps it): exact at any angle for a punctual light where it
    is the texel's light; 0 where d is under ns."""
    cos = np.einsum("ij,ij->i", ns, d)
    return np.where(cos[:, None] > 1e-9, d / np.maximum(cos, 1e-9)[:, None], 0.0)


@dataclass(frozen=True)
class Directional:
    """l0 (t, 3): this pass's own E/pi; b (t, 3, 3): per colour, the sum of the pieces' c x beta
    (both averaged over 3 x 3 texels, SMOOTH);
    u (t, 3, 3): per colour b / l0 (0 where the colour is dark: ENCODING); std_error (t,): the
    standard error of the luminance's |u| from the rays' spread, before the 3 x 3 mean (an upper
    bound); images: per atlas (H, W, 9)
    float32 u (CHANNELS), dilated; rays: rays cast; shadow_rays_reused: the direct light's shadow
    rays toward the punctual lights taken instead of cast again."""

    l0: np.ndarray
    b: np.ndarray
    u: np.ndarray
    std_error: np.ndarray
    images: list
    rays_per_texel: int
    emitter_samples: int
    rays: int
    shadow_rays_reused: int

    def mono(self) -> np.ndarray:
        """(t, 3) one vector for the luminance (MonoSH), for comparison."""
        lum = self.l0 @ LUMINANCE
        u = np.einsum("c,tcx->tx", LUMINANCE, self.b) / np.where(lum > 1e-12, lum, 1.0)[:, None]
        u[lum <= 1e-12] = 0.0
        return u

    def summary(self, texels: Texels) -> dict:
        """The report's directional entry."""
        shown = texels.shown & texels.valid
        size = np.linalg.norm(np.einsum("c,tcx->tx", LUMINANCE, self.u[shown]), axis=1)
        se = self.std_error[shown]
        return {"encoding": ENCODING, "formula": FORMULA, "cone_degrees": float(np.degrees(CONE)),
                "rays_per_texel": self.rays_per_texel, "emitter_samples": self.emitter_samples, "rays": self.rays,
                "shadow_rays_reused": self.shadow_rays_reused,
                "texels": int(shown.sum()), "mean_length": float(size.mean()) if len(size) else 0.0,
                "median_std_error": float(np.median(se)) if len(se) else 0.0,
                "p95_std_error": float(np.percentile(se, 95)) if len(se) else 0.0}


def with_images(d: Directional, images: list, texels: Texels) -> Directional:
    """d with new images (stitched across seams: stages.seams), its u read back from them at the
    texels the images show."""
    u = d.u.copy()
    shown = np.flatnonzero(texels.shown)
    for k, img in enumerate(images):
        rows = shown[texels.atlas[shown] == k]
        u[rows] = img[texels.y[rows], texels.x[rows]].reshape(-1, 3, 3)
    return dataclasses.replace(d, images=images, u=u)


def shade(l0: np.ndarray, u: np.ndarray, n: np.ndarray, n_mapped: np.ndarray) -> np.ndarray:
    """(m, 3) E(n')/pi from L0 (m, 3), u (m, 3) (or (m, 3, 3) per colour), normals n, n' (m, 3)."""
    dn = n_mapped - n
    if u.ndim == 3:
        return l0 * np.maximum(0.0, 1.0 + np.einsum("icx,ix->ic", u, dn))
    return l0 * np.maximum(0.0, 1.0 + np.einsum("ix,ix->i", u, dn))[:, None]


def directional(scene: Scene, texels: Texels, patches: Patches, atlas: Atlas, tracer: Tracer, value: np.ndarray,
                rays: int, emitter_samples: int, rng: np.random.Generator, kept_shadow_rays=None) -> Directional:
    """Every valid texel's L1 vector (see the module), lit by the gathered lightmap `value`.
    kept_shadow_rays: per light of scene, the direct light's shadow rays toward it over the same
    texels and tracer (stages.direct.KeptShadowRays.select), taken instead of cast again; None
    (or None for a light): cast here."""
    t = len(texels)
    images = lit_images(texels, atlas, value)
    lights = EmitterSampler(scene)
    nee = emitter_samples if lights.total > 0 else 0
    env = scene.environment
    sky_nee = emitter_samples if env is not None and env.total > 0 else 0
    b = np.zeros((t, 3, 3))
    l0 = np.zeros((t, 3))
    var = np.zeros(t)
    cast, reused = _punctual(scene, texels, tracer, b, l0, kept_shadow_rays)

    def block(item):
        rows, stream = item
        keys = stream.random((len(rows), rays))
        jitter = stream.random((len(rows) * rays, 2))
        bb, ll, vv = np.zeros((len(rows), 3, 3)), np.zeros((len(rows), 3)), np.zeros(len(rows))
        n_cast = 0
        for a, z in pieces(len(rows), rays):
            origin, ns, d, _ = cosine_rays(texels, tracer, rays, rows[a:z], keys[a:z], jitter[a * rays:z * rays])
            density = rays * np.einsum("ij,ij->i", ns, d) / np.pi
            light, _ = radiance(scene, patches, atlas, tracer, images, origin, d, lights if nee else None, nee, density,
                                sky_nee)
            n_cast += len(d)
            sums.directional_sums(light, ns, d, rays, fit_table(), False, bb[a:z], ll[a:z], vv[a:z])
        if nee:
            n_cast += _emitters(scene, texels, tracer, lights, rows, stream, nee, rays, bb, ll)
        if sky_nee:
            n_cast += _environment(texels, tracer, env, rows, stream, sky_nee, rays, bb, ll)
        return rows, bb, ll, vv, n_cast

    streams = texel_streams(texels, rays, rng)
    for rows, bb, ll, vv, n in tracer.map_blocks(block, streams, [len(r) * rays for r, _ in streams]):
        b[rows] += bb
        l0[rows] += ll
        var[rows] = vv
        cast += n
    region = patches.texel_region if patches.texel_region is not None else texels.chart
    both = _smoothed(texels, atlas, region, np.concatenate([l0, b.reshape(t, 9)], 1), SMOOTH)
    l0, b = both[:, :3], both[:, 3:].reshape(t, 3, 3)
    lum = l0 @ LUMINANCE
    dark = lum <= 1e-12
    safe = np.where(dark, 1.0, lum)
    lit = l0[:, :, None] > 1e-12
    u = np.where(lit, b / np.where(lit, l0[:, :, None], 1.0), 0.0)
    u[~texels.valid] = 0.0
    se = np.where(dark, 0.0, np.sqrt(var) / safe)
    imgs, cov, charts = lightmap.images(texels, atlas, u.reshape(t, 9))
    # nine channels in one pass, each as alone; each footprint's ring from its own chart
    images = [dilate(i, c, ch, ow) for i, c, ch, ow in zip(imgs, cov, charts, lightmap.owners(texels, atlas))]
    return Directional(l0=l0, b=b, u=u, std_error=se, images=images,
                       rays_per_texel=rays, emitter_samples=nee, rays=cast, shadow_rays_reused=reused)


def _smoothed(texels: Texels, atlas: Atlas, region: np.ndarray, values: np.ndarray, r: int = 1) -> np.ndarray:
    """(t, C) each texel's mean of values over the (2r+1)^2 texels around it in its atlas that
    are shown and of its region (the lightmap's own visibility regions: no mean across a wall)."""
    out = np.zeros_like(values)
    count = np.zeros(len(values))
    w = np.asarray([s[0] for s in atlas.sizes], np.int64)[texels.atlas]
    h = np.asarray([s[1] for s in atlas.sizes], np.int64)[texels.atlas]
    base = texels.offset[texels.atlas]
    shown = texels.shown
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            x, y = texels.x.astype(np.int64) + dx, texels.y.astype(np.int64) + dy
            inside = (x >= 0) & (y >= 0) & (x < w) & (y < h)
            row = np.full(len(values), -1, np.int64)
            row[inside] = texels.lookup[base[inside] + y[inside] * w[inside] + x[inside]]
            ok = row >= 0
            ok[ok] = shown[row[ok]] & (region[row[ok]] == region[ok])
            out[ok] += values[row[ok]]
            count[ok] += 1
    keep = count == 0
    out[keep] = values[keep]
    return out / np.maximum(count, 1)[:, None]


def _punctual(scene: Scene, texels: Texels, tracer: Tracer, b: np.ndarray, l0: np.ndarray, taken=None) -> tuple:
    """Adds every punctual light's pieces at the texels' sub-samples into b and l0; (rays cast,
    rays taken). taken: per light of scene, the direct light's kept shadow rays toward it
    (stages.direct.KeptShadowRays.select) or None (cast here)."""
    if len(scene.lights) == 0 or len(texels) == 0:
        return 0, 0
    taken = [None] * len(scene.lights) if taken is None else list(taken)
    n_live = (texels.sample_triangle >= 0).sum(1).astype(np.float64)
    ti, _, p, ns, ng, origin = punctual_samples(scene, texels, tracer)
    cast = reused = 0
    for k in range(len(scene.lights)):
        e, L, n = punctual_light(scene, k, p, ns, ng, origin, tracer, taken[k])
        cast += n
        reused += 0 if taken[k] is None else int(taken[k][0].sum())
        c = e * scene.lights.intensity[k][None, :] / np.maximum(n_live[ti], 1)[:, None]
        r = along(ns, np.ascontiguousarray(L))
        for ch in range(3):
            l0[:, ch] += np.bincount(ti, weights=c[:, ch], minlength=len(texels))
            for x in range(3):
                b[:, ch, x] += np.bincount(ti, weights=c[:, ch] * r[:, x], minlength=len(texels))
    return cast, reused


def _environment(texels, tracer, env, rows, stream, samples, rays, bb, ll) -> int:
    """Next-event directions toward an environment map (as stages.direct.environment draws them,
    by the map's luminance, MIS-weighted against `rays` cosine rays) added into a block's bb, ll;
    shadow rays cast. A small bright sun in the map is what the cosine rays alone miss."""
    cast = 0
    keys = stream.random((len(rows), samples))
    u = stratified(len(rows), samples, stream)
    for a, z in pieces(len(rows), samples):
        c, ns, d, n = environment_next_event(texels, tracer, env, rows[a:z], keys[a:z], u[a * samples:z * samples],
                                             samples, rays)
        cast += n
        sums.directional_sums(c, ns, d, samples, fit_table(), False, bb[a:z], ll[a:z], np.zeros(z - a))
    return cast


def _emitters(scene, texels, tracer, lights, rows, stream, samples, rays, bb, ll) -> int:
    """Next-event samples toward emitters (as stages.direct.emitters casts them, MIS-weighted
    against `rays` cosine rays) added into a block's bb, ll; shadow rays cast."""
    keys = stream.random((len(rows), samples))
    jitter = stream.random((len(rows) * samples, 2))
    cast = 0
    for a, z in pieces(len(rows), samples):
        c, ns, L, n = next_event(scene, texels, tracer, lights, rows[a:z], keys[a:z], jitter[a * samples:z * samples],
                                 samples, rays)
        cast += n
        sums.directional_sums(c, ns, L, samples, fit_table(), False, bb[a:z], ll[a:z], np.zeros(z - a))
    return cast
