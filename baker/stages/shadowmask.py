"""Stage shadowmask (issue 29's `shadowmask` light mode): each texel's visibility of each
shadowmask light, for an engine that draws the light's direct light in real time and multiplies
it by this (Unity's Shadowmask). Channels come from stages.shadowmask_channels.assign_channels.

Visibility of light j at texel t = the mean, over the texel's live sub-samples (the very points,
normals and lifted ray origins stages.direct.punctual lights: punctual_samples), of the shadow
ray's transmittance toward the light (tracer.transmittance: 0 behind an opaque surface, the
layers' product through see-through ones, reduced to a number by its luminance weights), over the
same distance (to the light less twice the ray offset; directional: unbounded). A sample whose
geometric normal faces away from the light counts 0 (its own surface hides the light) and casts
no ray. Spot cones and range play no part: the engine applies them; what is stored is visibility
alone. Edges are antialiased by the mean: a texel half in shadow stores about 0.5.

Rays: one a live sample a light, where the sample faces the light: at most S x t per light (the
same count punctual() casts for a point light that reaches everything). Where the direct light
already cast a sample's ray (stages.direct.KeptShadowRays, handed over as `cast_before`: the same
ray, so the same transmittance bit for bit), it is taken from there and not cast again; the stage
casts only the rest, the samples facing the light that the direct light skipped (outside a spot's
cone or range, or with the shading normal turned away). `rays` counts the stage's own casts and
`rays_reused` the rays taken; their sum is what the stage cast alone.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from lightbake.core.colour import LUMINANCE
from lightbake.core.data import DIRECTIONAL, Atlas, Lights, Texels
from lightbake.io.images import dilate
from lightbake.rays.tracer import Tracer
from lightbake.stages import lightmap
from lightbake.stages.direct import punctual_samples, toward_light
from lightbake.stages.shadowmask_channels import CHANNELS, owned, unshadowed_light

log = logging.getLogger(__name__)
STAGE = "shadowmask"
# Stats' thresholds: a texel is "lit" or "shadowed" where its 8-bit value would be 255 or 0.
HALF_LEVEL = 0.5 / 255.0


@dataclass(frozen=True)
class Shadowmask:
    """Visibility of k shadowmask lights per texel.

    visibility: (t, 4) float32 in [0, 1], channel c the visibility of the light whose channel is
    c (0 where no light has that channel); channel: (k,) int8 each light's channel (-1: none, not
    computed); rays: (k,) int64 shadow rays the stage cast per light; seconds: (k,) float64 per
    light; mean: (k,) float64 mean visibility over the valid texels, weighted by their area; lit,
    shadowed: (k,) float64 fraction of the valid texels' area at visibility >= 1 - 0.5/255 and
    <= 0.5/255 (what the 8-bit texture stores as 255 and 0); rays_reused: (k,) int64 the rays
    per light taken from the direct light's (cast_before) instead of cast."""

    visibility: np.ndarray
    channel: np.ndarray
    rays: np.ndarray
    seconds: np.ndarray
    mean: np.ndarray
    lit: np.ndarray
    shadowed: np.ndarray
    rays_reused: np.ndarray

    def stats(self, names: list) -> list:
        """Per light a dict for a report: name, channel, rays, rays_reused, seconds, mean, lit, shadowed."""
        return [{"name": n, "channel": int(c), "rays": int(r), "rays_reused": int(ru), "seconds": float(s),
                 "mean_visibility": float(m), "lit_fraction": float(li), "shadowed_fraction": float(sh)}
                for n, c, r, ru, s, m, li, sh in zip(names, self.channel, self.rays, self.rays_reused, self.seconds, self.mean,
                                                     self.lit, self.shadowed)]


def light_visibility(lights: Lights, k: int, p: np.ndarray, ng: np.ndarray, origin: np.ndarray,
                     tracer: Tracer, cast_before: tuple | None = None) -> tuple[np.ndarray, int, int]:
    """(m,) float64 visibility of light k from points p (m, 3) metres with geometric normals ng
    (m, 3) and lifted ray origins (m, 3), the shadow rays cast and the rays reused: the ray, its
    length and the facing test as stages.direct.punctual_light's, without its cone or range.
    cast_before: (cast (m,) bool, transmittance (c, 3) float64) the same rays' results where the
    direct light cast them (KeptShadowRays.select; c = cast.sum()): those are taken, not cast."""
    L, dist, _ = toward_light(lights, k, p)
    facing = np.einsum("ij,ij->i", ng, L) > 0
    if lights.kind[k] != DIRECTIONAL:
        facing &= dist > 2 * tracer.offset  # a sample at the light: nothing to cast
    idx = np.flatnonzero(facing)
    out = np.zeros(len(p))
    if len(idx) == 0:
        return out, 0, 0
    if cast_before is None:
        passed = tracer.transmittance(origin[idx], L[idx], dist[idx] - 2 * tracer.offset)
        out[idx] = passed @ LUMINANCE
        return out, len(idx), 0
    cast, transmittance = cast_before
    if len(cast) != len(p) or len(transmittance) != int(cast.sum()):
        raise ValueError(f"{STAGE}: rays kept for {len(cast)} samples ({len(transmittance)} cast), the stage has "
                         f"{len(p)}: not the direct light's samples")
    taken = cast[idx]
    rest = idx[~taken]
    # The rows in the order one cast over idx would give them, so that the luminance is the same.
    passed = np.empty((len(idx), 3))
    passed[taken] = transmittance[(np.cumsum(cast) - 1)[idx[taken]]]
    if len(rest):
        passed[~taken] = tracer.transmittance(origin[rest], L[rest], dist[rest] - 2 * tracer.offset)
    out[idx] = passed @ LUMINANCE
    return out, len(rest), len(idx) - len(rest)


def shadowmask(texels: Texels, tracer: Tracer, lights: Lights, channel: np.ndarray,
               cast_before: list | None = None) -> Shadowmask:
    """Visibility of the k lights (the shadowmask lights alone, e.g. Lights.subset)
    at every texel, light j into column channel[j] (assign_channels' channel; lights at -1 are
    skipped: they fall back to baked). Lights sharing a channel (their reaches apart) give each
    texel the visibility of the one that lights it most (shadowmask_channels.owners over the mean
    of unshadowed_light on the texel's samples). cast_before: k entries, light j's (cast, transmittance)
    from the direct light's rays over the same texels and tracer (stages.direct.KeptShadowRays.select
    in the lights' order), or None for a light whose rays were not kept (all cast here)."""
    channel = np.asarray(channel, np.int8).reshape(-1)
    k, t = len(lights), len(texels)
    if len(channel) != k:
        raise ValueError(f"{STAGE}: {len(channel)} channels for {k} lights")
    if ((channel < -1) | (channel >= CHANNELS)).any():
        raise ValueError(f"{STAGE}: channels {channel.tolist()} must be 0 to {CHANNELS - 1} or -1")
    visibility = np.zeros((t, CHANNELS), np.float32)
    rays, reused, seconds = np.zeros(k, np.int64), np.zeros(k, np.int64), np.zeros(k)
    mean, lit, shadowed = np.zeros(k), np.zeros(k), np.zeros(k)
    before = [None] * k if cast_before is None else list(cast_before)
    if len(before) != k:
        raise ValueError(f"{STAGE}: {len(before)} lights' kept rays for {k} lights")
    if t == 0 or not (channel >= 0).any():
        return Shadowmask(visibility, channel, rays, seconds, mean, lit, shadowed, reused)
    n_live = (texels.sample_triangle >= 0).sum(1).astype(np.float64)
    ti, _, p, _, ng, origin = punctual_samples(None, texels, tracer)
    weight = np.where(texels.valid, texels.area, 0.0)
    total = max(float(weight.sum()), 1e-300)
    shared = {int(c) for c in channel[channel >= 0] if (channel == c).sum() > 1}
    per_light = {}
    for j in np.flatnonzero(channel >= 0):
        start = time.perf_counter()
        v, n, reused[j] = light_visibility(lights, int(j), p, ng, origin, tracer, before[j])
        per_texel = np.bincount(ti, weights=v, minlength=t) / np.maximum(n_live, 1)  # float64 sums
        per_texel = np.clip(per_texel, 0.0, 1.0)
        if int(channel[j]) in shared:
            per_light[int(j)] = per_texel
        else:
            visibility[:, channel[j]] = per_texel
        rays[j], seconds[j] = n, time.perf_counter() - start
        mean[j] = float(weight @ per_texel) / total
        lit[j] = float(weight @ (per_texel >= 1 - HALF_LEVEL)) / total
        shadowed[j] = float(weight @ (per_texel <= HALF_LEVEL)) / total
        log.info("%s: light %r channel %d: %d rays (%d reused), %.3f s, mean visibility %.3f", STAGE, lights.names[j],
                 int(channel[j]), n, reused[j], seconds[j], mean[j])
    for c in sorted(shared):
        members = np.flatnonzero(channel == c)
        light = [np.bincount(ti, weights=unshadowed_light(lights, int(j), p, ng), minlength=t) for j in members]
        visibility[:, c] = owned([per_light[int(j)] for j in members], light)
    return Shadowmask(visibility, channel, rays, seconds, mean, lit, shadowed, reused)


def images(texels: Texels, atlas: Atlas, visibility: np.ndarray, region: np.ndarray | None = None) -> list:
    """Per atlas the (H, W, 4) float32 shadowmask image of visibility (t, 4), dilated into the
    padding as the lightmaps are (stages.lightmap.images, then io.images.dilate with the regions:
    each chart's footprint's ring first, then push-pull). region: (t,) the lightmap's regions
    (Patches.texel_region), default the chart, as stages.lightmap.lightmaps takes it."""
    imgs, cov, charts = lightmap.images(texels, atlas, np.asarray(visibility, np.float32), region)
    return [np.clip(dilate(i, c, ch, ow), 0.0, 1.0).astype(np.float32)
            for i, c, ch, ow in zip(imgs, cov, charts, lightmap.owners(texels, atlas))]

