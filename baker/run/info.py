"""What a bake would do, without baking: load and unwrap, then count (lightbake info)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lightbake.core.data import DIRECTIONAL, POINT, SPOT
from lightbake.core.settings import Settings
from lightbake.io import load
from lightbake.rays import raster
from lightbake.stages import unwrap


def describe(path: str | Path, settings: Settings) -> dict:
    scene = load.load(path, settings.light_units, settings.animated)
    atlas = unwrap.unwrap(scene, settings)
    size = atlas.sizes[atlas.atlas].astype(np.float64)
    uv = atlas.uv.astype(np.float64)
    texels = float((0.5 * np.abs(raster.cross2(uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0])) * size[:, 0] * size[:, 1]).sum())
    patches = texels / settings.patch_texels ** 2
    kinds = scene.lights.kind
    emissive = scene.materials.emission.max(1) > 0
    return {
        "input": str(path),
        "primitives": len(scene.instances),
        "meshes": len(set(scene.instances.mesh.tolist())),
        "triangles": scene.triangle_count,
        "degenerate_triangles": int((scene.areas <= 0).sum()),
        "surface_m2": float(scene.areas.sum()),
        "bounds": scene.bounds.tolist(),
        "materials": len(scene.materials.names),
        "emissive_materials": int(emissive.sum()),
        "lights": {"point": int((kinds == POINT).sum()), "spot": int((kinds == SPOT).sum()),
                   "directional": int((kinds == DIRECTIONAL).sum())},
        "cameras": [c["name"] for c in scene.cameras],
        "atlases": [[int(w), int(h)] for w, h in atlas.sizes],
        "unwrap": "reuse TEXCOORD_1" if atlas.reused.all() else "xatlas",
        "texels_per_metre": atlas.texels_per_metre,
        "texels_estimate": int(round(texels)),
        "patches_estimate": int(round(patches)),
        "rays_estimate": {"form_factors": int(patches * settings.rays("ff_rays")),
                          "gather": int(texels * max(settings.rays("gather_rays"), settings.rays("emitter_samples"))),
                          "direct": int(texels * (settings.rays("emitter_samples") + 4 * len(kinds)))},
        "quality": settings.quality,
        "left_out": scene.skipped,
    }


def format_text(f: dict) -> str:
    lights = ", ".join(f"{v} {k}" for k, v in f["lights"].items() if v) or "none"
    lines = [f"{f['input']}:",
             f"  {f['meshes']} meshes, {f['primitives']} primitive placements, {f['triangles']} triangles "
             f"({f['degenerate_triangles']} degenerate), {f['surface_m2']:.4g} m^2",
             f"  {f['materials']} materials ({f['emissive_materials']} emissive); punctual lights: {lights}; "
             f"cameras: {', '.join(f['cameras']) or 'none'}",
             f"  unwrap: {f['unwrap']}, {len(f['atlases'])} atlas(es) {', '.join(f'{w}x{h}' for w, h in f['atlases'])}, "
             f"{f['texels_per_metre']:.4g} texels per metre",
             f"  about {f['texels_estimate']} texels and {f['patches_estimate']} patches; {f['quality']} quality casts "
             f"about {sum(f['rays_estimate'].values()) / 1e6:.2f} M rays"]
    for x in f["left_out"]:
        lines.append(f"  left out: {x['what']}: {x['reason']}")
    return "\n".join(lines)
