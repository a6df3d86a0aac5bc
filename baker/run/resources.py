"""Memory a bake will need, estimated before the heavy stages (after unwrap: the atlas sizes are
known), so that a bake that would not fit is refused with a message naming what to lower.

The model: what the bake holds from the direct light on, plus the largest of the passes that come
and go on top of it (their memory is freed between them and the allocator reuses it):

    held = FIXED + PER_TRIANGLE n + PER_TEXEL t + PER_EXTRA_PAIR (raster pairs - t)
           + PER_ATLAS_TEXEL (sum of W H) + 4 t G (the gather rays' kept hits)
           + the --relightable bases (counted from what they hold, not fitted) + the decoded textures
           + KEPT_RAY_PER_SAMPLE S t per shadowmask light (at most 4) and, with --directional, per
             baked light (the direct light's shadow rays kept for the shadowmask and directional
             stages, stages.direct.KeptShadowRays; counted, not fitted)
    passes: the form factors' ray blocks in flight (PER_BLOCK_RAY a ray, one block a thread) and
           the matrix's build (16 q N_ff); the gather's pieces in flight (PER_BLOCK_RAY) and its
           blocks' random numbers and hits (PER_GATHER_BLOCK_RAY); the final gather's lookups
           (LOOKUP_PER_RAY a ray of its LOOKUP_ROWS-texel chunks); adaptive sampling's batch of
           hits and merged estimates (its worst case: every texel refined to MAX_FACTOR); the
           lightmap's images (LIGHTMAP_PER_ATLAS_TEXEL)
    bytes = held + the largest pass

t texels from the atlas's uv area, q = t / patch_texels^2 patches, G the gather rays (or emitter
samples, the larger). The constants were fitted to peak resident memory measured on these
machines (`python benchmarks/memory.py`, the Cornell box at six settings, the watermark taken from
the resident size after the warm-up's freed memory is returned to the system): the estimate is
0.96 to 1.12 of the measured peaks. Before (a sum of every term, fitted before the gather worked
on its blocks in pieces and before the packing): 0.86 to 1.43.
"""

from __future__ import annotations

import os

import numpy as np

from lightbake.core.data import Atlas, Scene
from lightbake.core.errors import BakeError
from lightbake.core.settings import Settings
from lightbake.rays.raster import cross2
from lightbake.stages.adaptive import BATCH_RAYS, MAX_FACTOR
from lightbake.stages.formfactors import patches_per_block
from lightbake.stages.gather import LOOKUP_ROWS
from lightbake.stages.gather_rays import PIECE_RAYS, texels_per_block
from lightbake.stages.lightmap import CANVAS
from lightbake.stages.texels import S as SAMPLES_PER_TEXEL

FIXED = 8e6
PER_TRIANGLE = 500.0
KEPT_RAY_PER_SAMPLE = 25.0  # a sample's cast flag (1 byte) and its ray's (3,) float64 transmittance (24), at most
PER_TEXEL = 1150.0  # the texels, patches and surface data, and the direct light's per-texel figures
PER_ATLAS_TEXEL = 80.0
PER_BLOCK_RAY = 115.0
PER_GATHER_BLOCK_RAY = 28.0  # a gather block's keys (8 bytes a ray), jitter (16) and patches met (4), not fitted
PER_EXTRA_PAIR = 20.0  # raster pairs beyond one a texel; fitted to the 1M-triangle city (2.84 GiB measured)
ADAPTIVE_PER_TEXEL = 120.0  # the (t, 3) float64 estimates adaptive sampling merges its rounds into (five)
LOOKUP_PER_RAY = 46.0  # the final gather's lookups: (rows, G, 3) float64 values, their pair differences, indices
LIGHTMAP_PER_ATLAS_TEXEL = 190.0  # the lightmap stage's images (dilation, seams, encodings) over the atlas
DENOISER_PER_PIXEL = 560.0  # OIDN's buffers, bytes a canvas pixel (a 512 x 512 canvas: 157 MB measured)
SAFE_SHARE = 0.5  # of physical memory, the default --max-memory


def texel_count(atlas: Atlas) -> float:
    live = atlas.atlas >= 0
    size = atlas.sizes[np.maximum(atlas.atlas, 0)].astype(np.float64)
    uv = atlas.uv.astype(np.float64)
    area = 0.5 * np.abs(cross2(uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]))
    return float((area * size[:, 0] * size[:, 1])[live].sum())


def raster_pairs(atlas: Atlas) -> float:
    """(triangle, texel) pairs the conservative rasterisation examines: per triangle about its
    texel-space area + perimeter + 1. Many small triangles per texel make many more pairs than
    texels (the 1M-triangle city of benchmarks/city.py: 9.6 M pairs for 1.6 M texels)."""
    live = atlas.atlas >= 0
    size = atlas.sizes[np.maximum(atlas.atlas, 0)].astype(np.float64)
    uv = atlas.uv.astype(np.float64) * size[:, None, :]
    area = 0.5 * np.abs(cross2(uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]))
    edges = sum(np.linalg.norm(uv[:, (k + 1) % 3] - uv[:, k], axis=1) for k in range(3))
    return float((area + edges + 1)[live].sum())


def _in_flight(items: float, per: int, per_block, threads: int, piece: int | None = None) -> float:
    """Rays in the blocks that `threads` threads hold at once, for items (patches or texels) of
    `per` rays each split as the stage splits them (per_block(items, per) items a block); with
    piece, in the pieces of at most that many rays a block is worked on in (gather_rays.pieces)."""
    n = max(int(round(items)), 1)
    size = per_block(n, per)
    blocks = -(-n // size)
    rays = size * per if piece is None else min(size, max(piece // max(per, 1), 1)) * per
    return float(min(blocks, threads) * rays)


def estimate(scene: Scene, atlas: Atlas, settings: Settings) -> dict:
    """Bytes a bake will need at its peak: {"bytes", "terms": each term's bytes, "held": the
    terms held throughout, "passes": those of which only the largest counts, "peak_pass": it}."""
    t = texel_count(atlas)
    q = t / settings.patch_texels ** 2
    ff, g = settings.rays("ff_rays"), max(settings.rays("gather_rays"), settings.rays("emitter_samples"))
    threads = max(1, int(settings.threads or 1))  # each thread holds one ray block
    gather_rays = settings.rays("gather_rays")
    held = {
        "scene": FIXED + PER_TRIANGLE * scene.triangle_count,
        "texels": PER_TEXEL * t + PER_EXTRA_PAIR * max(raster_pairs(atlas) - t, 0.0),
        "images": PER_ATLAS_TEXEL * float(np.prod(atlas.sizes, axis=1).sum()),
        "gather_hits": 4.0 * t * gather_rays,
        "relight_bases": _relight_bases(scene, atlas, settings, t, q),
        "textures": texture_bytes(scene),
        "kept_shadow_rays": KEPT_RAY_PER_SAMPLE * SAMPLES_PER_TEXEL * t * _kept_ray_lights(scene, settings),
    }
    passes = {
        "ray_blocks": PER_BLOCK_RAY * _in_flight(t, g, texels_per_block, threads, PIECE_RAYS)
        + PER_GATHER_BLOCK_RAY * _in_flight(t, g, texels_per_block, threads),
        "form_factors": PER_BLOCK_RAY * _in_flight(q, ff, patches_per_block, threads) + 16.0 * q * ff,
        "lookups": LOOKUP_PER_RAY * min(t, LOOKUP_ROWS) * gather_rays,
        # Adaptive sampling's rounds hold their hits a batch at a time (stages.adaptive), and the
        # texels' estimates while they merge.
        "adaptive": (4.0 * min(BATCH_RAYS, t * gather_rays * MAX_FACTOR // 2) + ADAPTIVE_PER_TEXEL * t
                     if settings.target > 0 and gather_rays > 0 else 0.0),
        "lightmap": LIGHTMAP_PER_ATLAS_TEXEL * float(np.prod(atlas.sizes, axis=1).sum()),
    }
    peak = max(passes, key=passes.get)
    return {"bytes": float(sum(held.values()) + passes[peak]), "terms": {**held, **passes}, "held": sorted(held),
            "passes": sorted(passes), "peak_pass": peak}


def _kept_ray_lights(scene: Scene, settings: Settings) -> int:
    """The lights whose shadow rays the direct light keeps: the shadowmask lights, at most one a
    channel (a light without one is baked whole and keeps none), and with --directional the baked
    ones (run.bake's _rays_kept_for), at most every light."""
    from lightbake.core.lighting_settings import BAKED, SHADOWMASK
    from lightbake.stages.shadowmask_channels import CHANNELS
    lighting = getattr(scene, "lighting", None)
    if lighting is None:
        return len(scene.lights) if settings.directional else 0
    mode = np.asarray(lighting.lights.mode)
    kept = min(int((mode == SHADOWMASK).sum()), CHANNELS)
    if settings.directional:
        kept = min(kept + int((mode == BAKED).sum()), len(mode))
    return kept


def texture_bytes(scene: Scene) -> float:
    """What the scene's decoded textures hold (8-bit RGBA: load decodes each image once per colour
    space; the float images of tests and the like count their own size)."""
    seen = {}
    for m in scene.materials.maps or []:
        for ref in (m.base, m.emissive, m.metallic_roughness):
            if ref is not None:
                seen[id(ref.image)] = ref.image.nbytes
    return float(sum(seen.values()))


def _relight_bases(scene: Scene, atlas: Atlas, settings: Settings, t: float, q: float) -> float:
    """--relightable keeps, per basis (each punctual light, each emissive material kept apart and
    the rest), its direct light (t, 3),
    its radiosity (q, 3) and, denoising, its denoised images (float32 RGB per atlas texel); and its
    peak comes while the bases are denoised, with the data of the ray stages still held: the
    denoiser's working set (DENOISER_PER_PIXEL of its largest canvas) adds to it. Measured on
    Blender's Cornell box at 256, 512 and 768 texels (three bases: the rest, the point light, the
    lamp): 22, 33 and 133 MB more than a plain bake's peak, against 46, 170 and 202 MB here
    (/usr/bin/time -f %M python -m cli.main bake fixtures/blender/cornell.glb ... --resolution N
    [--relightable])."""
    if not settings.relightable:
        return 0.0
    from lightbake.stages.direct import emissive_bases
    k = len(scene.lights) + len(emissive_bases(scene))
    if not k:
        return 0.0
    pixels = float(np.prod(atlas.sizes, axis=1).sum())
    denoiser = DENOISER_PER_PIXEL * min(pixels, CANVAS ** 2) + 12.0 * (k + 1) * pixels if settings.denoise_on else 0.0
    return (k + 1) * (24.0 * t + 24.0 * q) + denoiser


def machine_memory() -> float:
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 8e9


def check(scene: Scene, atlas: Atlas, settings: Settings) -> dict:
    """The estimate; raises BakeError('memory', ...) when it passes the limit."""
    est = estimate(scene, atlas, settings)
    limit = settings.max_memory if settings.max_memory is not None else SAFE_SHARE * machine_memory()
    if est["bytes"] > limit:
        big = max(est["held"] + [est["peak_pass"]], key=est["terms"].get)
        lower = {"texels": "--resolution or --texel-size (fewer texels)", "images": "--resolution or --max-size",
                 "gather_hits": "--quality or --gather-rays", "form_factors": "--ff-rays or --patch-size (larger)",
                 "ray_blocks": "--quality", "scene": "the scene's triangle count",
                 "relight_bases": "the lights and emissive materials, or leave out --relightable",
                 "textures": "the textures' sizes (they are held as 8-bit RGBA)",
                 "adaptive": "--target-error (larger, or 0 for none) or --resolution",
                 "lookups": "--quality or --gather-rays", "lightmap": "--resolution or --max-size"}[big]
        raise BakeError("memory", f"{scene.path}: the bake would need about {est['bytes'] / 2**30:.2f} GiB, over "
                                  f"--max-memory {limit / 2**30:.2f} GiB; most goes to {big.replace('_', ' ')}: "
                                  f"lower {lower}")
    est["limit"] = limit
    return est
