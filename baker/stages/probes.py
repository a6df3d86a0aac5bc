"""Stage probes (`--probes SPACING|auto`): an irradiance volume of light probes for dynamic
objects, each the SH L2 projection (9 coefficients x RGB) of the irradiance there, divided by pi
in the lightmap's units: E(n) / pi = sum_i sh[i] Y_i(n), Y_i the real SH basis in three.js
SphericalHarmonics3's order and normalisation (BASIS). A diffuse object of albedo a at a probe
shows a x sum_i sh[i] Y_i(n), as a lightmapped surface shows a x its lightmap.

The probes stand on a grid over the scene's bounds at SPACING metres (auto: the longest side over
AUTO_STEPS, coarser where that would make more than MAX_PROBES), centred in them. Each casts
RAYS[quality] rays over the sphere (a spherical Fibonacci set, turned at random per probe); a
ray brings what it meets: the sky where it escapes, albedo x the gathered lightmap (before
denoising: the rays average its noise) where it meets a surface's front, nothing where it meets
a back. Emitters' own light comes from these rays and from next-event estimation, weighted by
the balance heuristic (stages.incoming; EMITTER_SHARE of the rays' count of points on emissive triangles, chosen
by power as stages.direct chooses them, a shadow ray each): a small bright lamp is what
uniform rays miss (in the Cornell box, from 8,192 rays alone, the L2 irradiance was 5.3% of its
peak off that from 65,536; with these samples 1.3%).
The radiance's SH projection is convolved with the clamped cosine (bands x 1, 2/3, 1/4) to give
E / pi. L2 is what engines' probes hold, and it cannot follow a small bright source: in the
Cornell box, below its lamp, L2's irradiance sideways is 4.7% of its peak above what the
cosine-weighted rays give (tests/test_probes.py). A probe that sees backs on more than INSIDE
of its rays is inside geometry: it is moved a quarter spacing along each axis in turn until one
position is free, else marked invalid (its coefficients zero).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lightbake.core.colour import LUMINANCE
from lightbake.core.data import DIRECTIONAL, Atlas, Lights, Patches, Scene, Texels
from lightbake.core.sh import basis
from lightbake.rays.tracer import Tracer
from lightbake.stages.direct import EmitterSampler
from lightbake.stages.incoming import lit_images
from lightbake.stages.incoming import radiance as incoming
from lightbake.stages.shadowmask_channels import CHANNELS, owned, unshadowed_light

STAGE = "probes"
RAYS = {"draft": 1024, "medium": 8192, "high": 32768}  # rays a probe
EMITTER_SHARE = 0.25
AUTO_STEPS = 8
MAX_PROBES = 4096  # auto's most
MAX_ASKED = 1 << 18  # a spacing that asks for more probes is refused
INSIDE = 0.25
BANDS = np.array([1.0] + [2.0 / 3.0] * 3 + [0.25] * 5)  # clamped-cosine convolution / pi, per coefficient
ENCODING = "sh9-irradiance"


def evaluate(sh: np.ndarray, n: np.ndarray) -> np.ndarray:
    """E(n) / pi: (m, 3) at unit normals n (m, 3) from one probe's sh (9, 3)."""
    return basis(n) @ sh


@dataclass(frozen=True)
class Probes:
    """origin (3,), spacing metres, dims (3,) probes along x, y, z; position (p, 3) (moved out of
    geometry where it was inside), sh (p, 9, 3), valid (p,) bool, x fastest then y then z;
    rays_per_probe, rays cast."""

    origin: np.ndarray
    spacing: float
    dims: tuple
    position: np.ndarray
    sh: np.ndarray
    valid: np.ndarray
    rays_per_probe: int
    rays: int
    occlusion: np.ndarray | None = None  # (p, 4) float32 shadowmask lights' visibility (`occlusion`), or None

    def as_json(self) -> dict:
        """The OUT_probes.json document (and the glTF scene's extras.lightbake.probes); with
        occlusion, each probe's "occlusion": 4 visibilities in the shadowmask's channels (RGBA)."""
        doc = {"encoding": ENCODING, "origin": [float(v) for v in self.origin], "spacing": float(self.spacing),
                "dims": [int(v) for v in self.dims], "order": "x fastest, then y, then z",
                "basis": "three.js SphericalHarmonics3: 0.282095; 0.488603 y, z, x; 1.092548 xy, yz; "
                         "0.315392 (3z^2 - 1); 1.092548 xz; 0.546274 (x^2 - y^2)",
                "meaning": "E(n)/pi in the lightmap's units = sum over i of sh[i] x Y_i(n)",
                "probes": [{"position": [float(v) for v in p], "sh": [[float(c) for c in rgb] for rgb in s],
                            "valid": bool(ok)} for p, s, ok in zip(self.position, self.sh, self.valid)]}
        if self.occlusion is not None:
            doc["occlusion_meaning"] = ("visibility 0-1 of the shadowmask light of each channel (RGBA, as "
                                        "extras.lightbake.shadowmask_channel), from the probe's position")
            for entry, occ in zip(doc["probes"], self.occlusion):
                entry["occlusion"] = [float(v) for v in occ]
        return doc


def grid(bounds: np.ndarray, spacing: float | None) -> tuple:
    """(origin, spacing, dims): ceil(extent / spacing) probes along each axis (at least one),
    `spacing` metres apart, centred in the bounds, so that none stands on the bounds' faces (the
    outer walls); origin is the first probe's position. spacing None: auto (see the module)."""
    lo, hi = np.asarray(bounds[0], float), np.asarray(bounds[1], float)
    extent = np.maximum(hi - lo, 1e-9)
    if spacing is None:
        spacing = float(extent.max()) / AUTO_STEPS
        while np.prod(np.ceil(extent / spacing)) > MAX_PROBES:
            spacing *= 1.25
    dims = np.maximum(np.ceil(extent / spacing - 1e-9), 1).astype(int)
    if np.prod(dims.astype(float)) > MAX_ASKED:
        from lightbake.core.errors import SettingsError
        raise SettingsError(STAGE, f"--probes {spacing:g}: {' x '.join(str(v) for v in dims)} probes over the "
                                   f"scene's {' x '.join(f'{v:.3g}' for v in extent)} m, more than {MAX_ASKED}; "
                                   "give a larger spacing or 'auto'")
    origin = (lo + hi) / 2 - (dims - 1) / 2 * spacing
    return origin, float(spacing), tuple(int(v) for v in dims)


def directions(n: int) -> np.ndarray:
    """n points of a spherical Fibonacci set (equal areas)."""
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    r = np.sqrt(np.maximum(1 - z * z, 0))
    phi = np.pi * (3 - np.sqrt(5)) * k
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.diag(r))


def probes(scene: Scene, texels: Texels, patches: Patches, atlas: Atlas, tracer: Tracer, value: np.ndarray,
           spacing: float | None, rays: int, rng: np.random.Generator) -> Probes:
    """The irradiance volume of the scene, lit by the gathered lightmap `value` (t, 3)."""
    origin, spacing, dims = grid(scene.bounds, spacing)
    ix, iy, iz = np.meshgrid(*[np.arange(d) for d in dims], indexing="ij")
    idx = np.stack([ix.ravel(order="F"), iy.ravel(order="F"), iz.ravel(order="F")], 1)  # x fastest
    position = origin + idx * spacing
    images = lit_images(texels, atlas, value)
    base = directions(rays)
    p = len(position)
    sh = np.zeros((p, 9, 3))
    valid = np.zeros(p, bool)
    cast = 0
    nudges = [np.zeros(3)] + [s * 0.25 * spacing * e for e in np.eye(3) for s in (1, -1)]
    lights = EmitterSampler(scene)
    samples = max(int(EMITTER_SHARE * rays), 1) if lights.total > 0 else 0
    for k in range(p):
        turn = _rotation(rng)
        d = base @ turn.T
        for offset in nudges:
            at = position[k] + offset
            radiance, back = incoming(scene, patches, atlas, tracer, images, np.repeat(at[None], len(d), 0), d,
                                      lights if samples else None, samples, len(d) / (4 * np.pi))
            cast += rays
            if back <= INSIDE:
                position[k], valid[k] = at, True
                coeff = (4 * np.pi / rays) * (basis(d).T @ radiance)
                if samples:
                    coeff = coeff + _emitters(scene, tracer, lights, at, samples, rays, rng)
                    cast += samples
                sh[k] = coeff * BANDS[:, None]
                break
    return Probes(origin=origin, spacing=spacing, dims=dims, position=position, sh=sh, valid=valid,
                  rays_per_probe=rays, rays=cast)


def occlusion(position: np.ndarray, valid: np.ndarray, tracer: Tracer, lights: Lights, channel: np.ndarray) -> np.ndarray:
    """(p, 4) float32: each probe's visibility of the shadowmask lights (issue 29), light j in
    column channel[j] (shadowmask_channels.assign_channels; the texture's channels), 0 in unused
    columns, for invalid probes and lights at -1. One shadow ray a probe a light, from the probe
    itself (it stands off every surface: no lift), over the distance to the light less the ray
    offset (directional: unbounded); its transmittance weighted by luminance, as the texels'
    (stages.shadowmask); lights sharing a channel give a probe the visibility of the one that
    lights it most, unshadowed (shadowmask_channels.unshadowed_light). Add it to a Probes with
    dataclasses.replace(probes, occlusion=...)."""
    position = np.asarray(position, np.float64).reshape(-1, 3)
    channel = np.asarray(channel, np.int8).reshape(-1)
    out = np.zeros((len(position), CHANNELS), np.float32)
    keep = np.flatnonzero(np.asarray(valid, bool))
    if len(keep) == 0:
        return out
    at = position[keep]
    shared = {}  # per shared channel (lights with their reaches apart) its lights' visibilities and light
    for j in np.flatnonzero(channel >= 0):
        if lights.kind[j] == DIRECTIONAL:
            L = np.broadcast_to(-np.asarray(lights.direction[j], np.float64), at.shape)
            dist = np.full(len(at), 1e30)
        else:
            w = np.asarray(lights.position[j], np.float64) - at
            dist = np.linalg.norm(w, axis=1)
            L = w / np.maximum(dist, 1e-300)[:, None]
        go = dist > tracer.offset  # a probe on the light sees it
        v = np.ones(len(at))
        if go.any():
            v[go] = tracer.transmittance(at[go], L[go], dist[go] - tracer.offset) @ LUMINANCE
        v = np.clip(v, 0.0, 1.0)
        c = int(channel[j])
        if (channel == c).sum() > 1:
            shared.setdefault(c, ([], []))[0].append(v)
            shared[c][1].append(unshadowed_light(lights, int(j), at))
        else:
            out[keep, c] = v
    for c, (values, light) in shared.items():  # each probe: the light lighting it most, as the texels
        out[keep, c] = owned(values, light)
    return out


def _emitters(scene, tracer, lights, at, n, rays, rng):
    """(9, 3) SH projection of the emitted radiance reaching `at`, from n points on emissive
    triangles (by power, uniform within each) and a shadow ray to each: sum of
    weight Le Y(w) / pdf(w) / n, pdf in solid angle, weight the balance heuristic against the
    `rays` uniform rays (stages.incoming.radiance gives them the rest)."""
    tri = np.minimum(np.searchsorted(lights.cdf, rng.random(n)), len(lights.cdf) - 1)
    r1, r2 = np.sqrt(rng.random(n)), rng.random(n)
    bary = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], 1)
    point = np.einsum("mk,mkj->mj", bary, scene.positions[tri])
    to = point - at
    dist = np.linalg.norm(to, axis=1)
    ok = dist > 1e-9
    w = to / np.maximum(dist, 1e-12)[:, None]
    cos_l = -np.einsum("ij,ij->i", tracer.geometric_normals[tri], w)
    cos_l = np.where(lights.double_sided[tri], np.abs(cos_l), cos_l)
    ok &= cos_l > 1e-6
    idx = np.flatnonzero(ok)
    if len(idx) == 0:
        return np.zeros((9, 3))
    seen = ~tracer.occluded(np.repeat(at[None], len(idx), 0), w[idx], dist[idx] * (1 - 1e-5) - tracer.offset)
    idx = idx[seen]
    pdf = lights.power[tri[idx]] / lights.total / lights.areas[tri[idx]] * dist[idx] ** 2 / cos_l[idx]
    le = lights.emission(tri[idx], bary[idx])
    weight = n * pdf / (n * pdf + rays / (4 * np.pi))
    return basis(w[idx]).T @ (le * (weight / pdf)[:, None]) / n
