"""What a bake would do, without baking: load and unwrap, then count (lightbake info)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lightbake.core.data import DIRECTIONAL, POINT, SPOT
from lightbake.core.seeds import Seeds
from lightbake.core.settings import Settings
from lightbake.io import load
from lightbake.rays.tracer import Tracer
from lightbake.run import modes
from lightbake.stages import ao, directional, patches, probes, sides, surface, texels, unwrap


def describe(path: str | Path, settings: Settings) -> dict:
    """What the bake of path with settings would make, from its geometry stages run as the bake
    runs them (load, sides, unwrap, texels, patches: seconds where the light stages take minutes),
    so the atlases, texels and patches are the bake's own; the rays are estimated from them."""
    scene = load.load(path, settings.light_units, settings.animated, settings.object_rules, settings.light_mode)
    light_modes = modes.plan(scene)
    seeds = Seeds.of(settings.seed)
    surf = surface.Surface(scene)
    tracer = Tracer(scene, settings.threads, settings.chunk_rays, surf, seeds.tracer)
    baked = scene  # with the back copies of double-sided surfaces seen from behind, as the bake makes them
    try:
        if scene.materials.double_sided[scene.material].any():
            seen = sides.back_visible(scene, tracer, seeds.sides)
            if seen.any():
                baked, _ = sides.add_back_faces(scene, seen)
                surf = surface.Surface(baked)
                tracer.set_scene(baked, surf)
        if len(light_modes.shadowmask_lights()):  # the channels as the bake assigns them (a few rays a light)
            light_modes = modes.assign(modes.without_realtime(baked, light_modes), light_modes, tracer)[0]
        atlas = unwrap.unwrap(baked, settings)
        tx = texels.texels(baked, atlas, tracer, seeds.texels)
        pt = patches.patches(tx, baked, atlas, settings.patch_texels, tracer, surface.texel_surface(baked, tx, surf))
    finally:
        tracer.close()
    texel_count, patch_count = float(len(tx)), float(len(pt))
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
        "unwrap": "reuse TEXCOORD_1" if atlas.reused.all() else ("xatlas, packed by footprints" if atlas.footprints
                                                                 else "xatlas"),
        "texels_per_metre": atlas.texels_per_metre,
        "used": texels.used_share(tx, atlas.sizes),
        "texel_density": texels.texel_density(baked, atlas),
        "texels_estimate": int(round(texel_count)),
        "patches_estimate": int(round(patch_count)),
        "rays_estimate": {"form_factors": int(patch_count * settings.rays("ff_rays")),
                          "gather": int(texel_count * max(settings.rays("gather_rays"), settings.rays("emitter_samples"))),
                          "direct": int(texel_count * (settings.rays("emitter_samples") + 4 * len(kinds))),
                          **_maps_rays(scene, settings, texel_count, bool(emissive.any()), len(kinds))},
        "quality": settings.quality,
        "left_out": scene.skipped,
        "objects": load.changed_objects(scene),
        "light_modes": light_modes.report(),
    }


def _maps_rays(scene, settings: Settings, texel_count: float, emitters: bool, lights: int) -> dict:
    """The rays of the maps asked for beyond the lightmap (--ao, --probes, --directional), as
    their stages cast them; the probes' grid as stages.probes makes it (a spacing asking for too
    many probes is refused here as the bake would refuse it)."""
    q = settings.quality
    out = {}
    if settings.ao is not None:
        out["ao"] = int(texel_count * ao.RAYS[q])
    if settings.probes is not None:
        _, _, dims = probes.grid(scene.bounds, None if settings.probes == "auto" else float(settings.probes))
        per = probes.RAYS[q] + (max(int(probes.EMITTER_SHARE * probes.RAYS[q]), 1) if emitters else 0)
        out["probes"] = int(np.prod(dims) * per)
    if settings.directional:
        out["directional"] = int(texel_count * (directional.RAYS[q] + (directional.EMITTER_SAMPLES[q] if emitters else 0)
                                                 + 4 * lights))
    return out


def format_text(f: dict) -> str:
    lights = ", ".join(f"{v} {k}" for k, v in f["lights"].items() if v) or "none"
    lines = [f"{f['input']}:",
             f"  {f['meshes']} meshes, {f['primitives']} primitive placements, {f['triangles']} triangles "
             f"({f['degenerate_triangles']} degenerate), {f['surface_m2']:.4g} m^2",
             f"  {f['materials']} materials ({f['emissive_materials']} emissive); punctual lights: {lights}; "
             f"cameras: {', '.join(f['cameras']) or 'none'}",
             f"  unwrap: {f['unwrap']}, {len(f['atlases'])} atlas(es) {', '.join(f'{w}x{h}' for w, h in f['atlases'])}, "
             f"{f['texels_per_metre']:.4g} texels per metre",
             f"  used (texels the charts touch): {', '.join(f'{u:.1%}' for u in f['used'])}; texel density per metre "
             f"(by surface area): median {f['texel_density']['median']:.4g}, 5-95% {f['texel_density']['p05']:.4g}-"
             f"{f['texel_density']['p95']:.4g}",
             f"  {f['texels_estimate']} texels and {f['patches_estimate']} patches (the bake's geometry stages run); "
             f"{f['quality']} quality casts about {sum(f['rays_estimate'].values()) / 1e6:.2f} M rays"]
    if f.get("light_modes"):
        lines.append("  light modes: " + ", ".join(_light_mode(x) for x in f["light_modes"]))
    for x in f["left_out"]:
        lines.append(f"  left out: {x['what']}: {x['reason']}")
    for x in f.get("objects", []):
        given = ", ".join(f"{k} = {str(v).lower() if isinstance(v, bool) else f'{v:g}'}" for k, v in x.items()
                          if k not in ("node", "index"))
        lines.append(f"  object '{x['node']}': {given}")
    return "\n".join(lines)


def _light_mode(x: dict) -> str:
    """One light's mode as info's text gives it: 'Lamp: shadowmask (light), channel 0'."""
    text = f"{x['name']}: {x['mode']} ({x['mode_from']})"
    if x["channel"] is not None:
        text += f", channel {x['channel']}"
    if x["fallback"] is not None:
        text += ", no channel free: baked whole"
    return text
