"""`--cache DIR`: keep what a bake's geometry decides, so that relighting re-solves only.

Two entries per scene, each under a SHA-256 key:
- geometry: the atlas, texels, patches and form factors. The key hashes the triangles after the
  sides stage, their normals, UVs, vertex colours and materials (albedo, alpha, sides, the
  textures' pixels), and the settings that shape these stages (resolution, texel size, atlas
  limits, padding, patch size, form-factor method and rays, unwrap, seed).
- lighting: direct light split per punctual light at unit intensity (direct.punctual), the
  emitters', the environment's and the gather rays' parts, and the gather rays' hits. The key
  hashes the geometry key, where the lights are and how they spread (kind, position, direction,
  cones, range, spot model), but not their colours or intensities; and the emission, sky and
  environment, the gather settings, and each light's mode (run.modes). With `--relightable`, the emission of the emissive
  materials kept apart (direct.emissive_bases) is left out too: only which they are counts.
- relight (with `--relightable`): each punctual light's and emissive material's radiosity and
  denoised lightmap apart (stages.relight), under the lighting key and the solver and denoising
  settings.
A second bake whose only change is light colours or intensities takes both entries: it casts no
ray, recombines direct light for the new intensities (direct.relight, in the order a cold bake
sums it, so the result is the same bits), solves and gathers. Radiosity is linear in the
emission; the solve itself is fast.

Entries are pickles written atomically; a damaged or foreign entry is ignored and rewritten. The
cache folder must be one you trust: unpickling runs code.
"""

from __future__ import annotations

import hashlib
import logging
import os
import pickle
import tempfile
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)
# 6: Atlas.footprints (stages.packing, --packing footprints);
# 5: Atlas.patch_group; 4: Texels.across; 3: lightbake.* types (DirectParts); 2: bases denoised within their noise
VERSION = b"lightbake-cache-6"
SHAPING = ("texel_size", "resolution", "max_size", "padding", "join_creases", "packing", "patch_texels", "form_factors",
           "force_unwrap", "seed")


def _h(*parts) -> "hashlib._Hash":
    h = hashlib.sha256(VERSION)
    for p in parts:
        _feed(h, p)
    return h


def _feed(h, p):
    if p is None:
        h.update(b"<none>")
    elif isinstance(p, np.ndarray):
        a = np.ascontiguousarray(p)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())
    elif isinstance(p, (list, tuple)):
        h.update(b"[")
        for x in p:
            _feed(h, x)
        h.update(b"]")
    else:
        h.update(repr(p).encode())


def _maps_digest(maps, emissive: bool, apart=()):
    out = []
    for k, m in enumerate(maps or []):
        if emissive:
            texture = None if m.emissive is None else (m.emissive.image, m.emissive.levels, m.emissive.wrap_s,
                                                       m.emissive.wrap_t, m.emissive.tex_coord, m.emissive.transform)
            out.append((None if k in apart else m.emissive_factor, texture))
        else:
            tex = [None if t is None else (t.image, t.levels, t.wrap_s, t.wrap_t, t.tex_coord, t.transform)
                   for t in (m.base, m.metallic_roughness)]
            out.append((m.base_factor, m.metallic, m.alpha_mode, m.alpha_cutoff, tex))
    return out


def geometry_key(scene, settings) -> str:
    mats = scene.materials
    shaping = [getattr(settings, k) for k in SHAPING] + [settings.rays("ff_rays")]
    return _h(scene.positions, scene.normals, scene.uv0, scene.uv1, scene.corner_vertex, scene.material,
              scene.instance, scene.color0, mats.albedo, mats.double_sided, _maps_digest(mats.maps, False),
              scene.instances.lightmapped, scene.front_triangles, scene.twin, shaping, *_node_settings(scene)).hexdigest()


def _node_settings(scene) -> list:
    """The per-node lighting settings that shape the geometry stages (lightmap, cast_shadows, scale:
    Scene.node_settings, from the extras and Settings.object_rules), only where some differ from
    the defaults, so that every other scene's key is what it was."""
    nodes = scene.node_settings()
    if nodes is None or not nodes.changed().any():
        return []
    return [b"node-settings", nodes.lightmap, nodes.cast_shadows, nodes.scale]


def lighting_key(scene, settings, geometry: str, apart=(), light_modes=None) -> str:
    """apart: the emissive materials direct.direct keeps apart (--relightable, direct.emissive_bases):
    they count by which they are, not by their emission (their parts are at unit emission).
    light_modes: (k,) each of the file's lights' mode (run.modes; --light-mode and the extras),
    which decides which lights the scene keeps and which direct light the lightmap takes."""
    li = scene.lights
    env = scene.environment
    emission = scene.materials.emission
    apart = [int(m) for m in apart]
    if apart:
        emission = emission.copy()
        emission[apart] = -1.0  # kept apart, at unit white: any emission
    return _h(geometry, li.kind, li.position, li.direction, li.range, li.inner_cone, li.outer_cone, li.spot_model,
              emission, _maps_digest(scene.materials.maps, True, apart), scene.sky,
              None if env is None else (env.image, env.rotation),
              [settings.rays("gather_rays"), settings.rays("emitter_samples"), settings.seed],
              None if light_modes is None else np.asarray(light_modes, np.int8)).hexdigest()


def relight_key(lighting: str, settings) -> str:
    """The `--relightable` bases (stages.relight): the lighting key and what shapes the solves and
    the denoising."""
    return _h(lighting, b"relight", settings.solver_tolerance, settings.solver_max_seconds, settings.denoise_on,
              settings.patch_texels).hexdigest()


class Cache:
    def __init__(self, folder):
        self.folder = Path(folder)

    def _path(self, kind: str, key: str) -> Path:
        return self.folder / kind / f"{key[:48]}.pickle"

    def get(self, kind: str, key: str):
        path = self._path(kind, key)
        if not path.exists():
            return None
        try:
            with open(path, "rb") as f:
                stored_key, value = pickle.load(f)
            if stored_key != key:
                return None
            return value
        except Exception as e:  # a damaged entry: bake and write it again
            log.warning("cache: %s unreadable (%s); ignored", path, e)
            return None

    def put(self, kind: str, key: str, value) -> None:
        path = self._path(kind, key)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp", suffix=".pickle")
            with os.fdopen(fd, "wb") as f:
                pickle.dump((key, value), f, protocol=pickle.HIGHEST_PROTOCOL)
            os.replace(tmp, path)
        except OSError as e:  # a full or read-only cache is not a failed bake
            log.warning("cache: cannot write %s (%s)", path, e)
