"""Bake settings: every default is written here once; the CLI reads them from this dataclass."""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field

import numpy as np

from lightbake.core import tolerances
from lightbake.core.errors import SettingsError
from lightbake.core.lighting_settings import DEFAULT_LIGHT_MODE, LIGHT_MODES, ObjectRule

# Rays per quality level: form-factor rays per patch, gather rays per texel, emitter (area light)
# samples per texel. Draft casts no gather rays: texels interpolate the patches' indirect light.
# target_error: adaptive sampling's goal, the relative 95% half-width per texel (stages.adaptive);
# 0 for none (draft casts no gather rays to refine).
QUALITY = {
    "draft": {"ff_rays": 64, "gather_rays": 0, "emitter_samples": 4, "target_error": 0.0},
    "medium": {"ff_rays": 256, "gather_rays": 64, "emitter_samples": 16, "target_error": 0.05},
    "high": {"ff_rays": 1024, "gather_rays": 256, "emitter_samples": 64, "target_error": 0.02},
}
# Without --max-rays, adaptive sampling's rounds cast at most this share of the rays cast before them.
ADAPTIVE_SHARE = 0.5
FORM_FACTOR_METHODS = ("montecarlo", "hemicube")
# How punctual light intensities are read (io.gltf_lights.light_convention): as the file states
# them, or undoing one of Blender's exporter lighting modes; auto: Blender's default for its files.
LIGHT_UNITS = ("auto", "gltf", "blender-spec", "blender-compat", "blender-raw")
LIGHTMAP_FORMATS = ("png", "rgbm", "exr", "ktx2", "ktx2-hdr")  # what the glTF carries (io.export)
# What node animations move (io.gltf_animation): baked at the stored pose, or left out of the bake.
ANIMATED = ("static", "skip")


@dataclass(frozen=True)
class Settings:
    """What a bake does. Lengths in metres, sizes in texels."""

    quality: str = "medium"
    seed: int = 0
    texel_size: float | None = None  # metres per texel; None: fit the atlas to `resolution`
    resolution: int = 256  # atlas size to fit when texel_size is None
    max_size: int = 4096  # largest atlas side; more atlases are made beyond it
    padding: int = 0  # texels between charts' bilinear footprints (unwrap.xatlas_padding)
    join_creases: bool = False  # xatlas's charts joined into nets across hard edges (stages.nets; unwrap.NETS)
    # "footprints": the fit to resolution packs xatlas's charts by their footprints (stages.packing); "xatlas": its own
    packing: str = "footprints"
    patch_texels: int = 4  # a patch is at most patch_texels x patch_texels texels of one chart
    form_factors: str = "montecarlo"
    ff_rays: int | None = None  # override of the quality preset
    gather_rays: int | None = None
    emitter_samples: int | None = None
    target_error: float | None = None  # adaptive sampling's relative 95% half-width per texel; None: the quality's
    max_rays: int | None = None  # the most rays the bake casts for its light (texels, form factors, gather and its
    # adaptive rounds; not --ao, --probes, --directional); None: the adaptive rounds cast at most ADAPTIVE_SHARE of
    # the rays before them
    error_map: bool = False  # also write OUT_errorK.exr, each texel's relative 95% half-width
    force_unwrap: bool = False
    solver_tolerance: float = tolerances.SOLVER_TOLERANCE
    solver_max_seconds: float = 600.0
    threads: int = field(default_factory=lambda: os.cpu_count() or 1)
    chunk_rays: int = 1 << 16  # rays per chunk handed to a worker thread
    lightmap_intensity: float | None = None  # MOZ_lightmap intensity; None: from the data
    denoise: bool | None = None  # OIDN RTLightmap per chart; None: on above draft quality
    seams: bool = True  # stitch the lightmap across chart boundaries on smooth surfaces (stages.seams)
    light_units: str = "auto"  # see io.gltf_lights.light_convention
    animated: str = "static"  # static | skip: what node animations move, see io.gltf_animation
    lightmap_format: str = "png"  # png | rgbm | exr | ktx2 | ktx2-hdr, see io.export
    fallback_unlit: bool = False  # also write OUT_unlit.glb (lighting in unlit base colour)
    max_memory: float | None = None  # bytes; None: half the machine's memory (run.resources)
    cache: str | None = None  # folder of cached geometry stages and direct light (run.cache); None: none
    relightable: bool = False  # each punctual light and emissive material solved and denoised apart (stages.relight)
    layers: bool = False  # also one lightmap per light layer, from the relightable bases (run.relightable.layers)
    sky: tuple | str | None = None  # uniform sky radiance (R, G, B) or an equirectangular .exr/.hdr; None: none
    ao: float | None = None  # ambient occlusion within this many metres into occlusionTexture (stages.ao); None: none
    probes: float | str | None = None  # light probe grid spacing in metres, or "auto" (stages.probes); None: none
    directional: bool = False  # also an L1 vector per texel for normal maps (stages.directional)
    # --settings' [[objects]] tables (core.lighting_settings.ObjectRule, io.gltf_settings.object_rules): per-node
    # lightmap, static, cast_shadows, scale (and the lights' keys), winning over the file's extras; () for none
    object_rules: tuple = ()
    light_mode: str = DEFAULT_LIGHT_MODE  # the mode of a light whose extras say none (core.lighting_settings, run.modes)

    def __post_init__(self):
        if self.quality not in QUALITY:
            raise SettingsError("settings", f"quality must be one of {', '.join(QUALITY)}, not {self.quality!r}")
        if self.form_factors not in FORM_FACTOR_METHODS:
            raise SettingsError(
                "settings", f"form factors must be one of {', '.join(FORM_FACTOR_METHODS)}, not {self.form_factors!r}"
            )
        if self.texel_size is not None and not (self.texel_size > 0):
            raise SettingsError("settings", f"texel size must be > 0 metres, not {self.texel_size}")
        for name, lo, hi in (("resolution", 8, 16384), ("max_size", 8, 16384), ("padding", 0, 64),
                             ("patch_texels", 1, 64), ("threads", 1, 1024)):
            v = getattr(self, name)
            if not (lo <= v <= hi):
                raise SettingsError("settings", f"{name} must be in [{lo}, {hi}], not {v}")
        for name in ("ff_rays", "gather_rays", "emitter_samples"):
            v = getattr(self, name)
            if v is not None and not (0 <= v <= 1 << 20):
                raise SettingsError("settings", f"{name} must be in [0, 2^20], not {v}")
        if self.target_error is not None and not (0 <= self.target_error < 10):
            raise SettingsError("settings", f"target error must be in [0, 10) (0: no adaptive sampling), "
                                            f"not {self.target_error}")
        if self.max_rays is not None and not (isinstance(self.max_rays, (int, np.integer)) and self.max_rays >= 0):
            raise SettingsError("settings", f"max rays must be a whole number >= 0, not {self.max_rays!r}")
        if self.ff_rays is not None and self.ff_rays < 1:
            raise SettingsError("settings", "ff_rays must be at least 1")
        if self.lightmap_format not in LIGHTMAP_FORMATS:
            raise SettingsError("settings", f"lightmap format must be one of {', '.join(LIGHTMAP_FORMATS)}, "
                                            f"not {self.lightmap_format!r}")
        if self.light_units not in LIGHT_UNITS:
            raise SettingsError("settings", f"light units must be one of {', '.join(LIGHT_UNITS)}, "
                                            f"not {self.light_units!r}")
        if self.animated not in ANIMATED:
            raise SettingsError("settings", f"animated must be one of {', '.join(ANIMATED)}, not {self.animated!r}")
        if not (isinstance(self.seed, (int, np.integer)) and 0 <= self.seed < 1 << 63):
            raise SettingsError("settings", f"seed must be an integer in [0, 2^63), not {self.seed!r}")
        if isinstance(self.sky, (str, os.PathLike)):
            if not str(self.sky).lower().endswith((".exr", ".hdr")):
                raise SettingsError("settings", f"sky file {self.sky} must be an equirectangular .exr or .hdr")
        elif self.sky is not None:
            sky = tuple(self.sky)
            if len(sky) != 3 or not all(isinstance(v, (int, float)) and np.isfinite(v) and v >= 0 for v in sky):
                raise SettingsError("settings", f"sky must be three finite radiances >= 0 (R, G, B), not {self.sky!r}")
        if self.ao is not None and not (isinstance(self.ao, (int, float)) and np.isfinite(self.ao) and self.ao > 0):
            raise SettingsError("settings", f"ao distance must be a finite number of metres > 0, not {self.ao!r}")
        if self.probes is not None and self.probes != "auto" and not (
                isinstance(self.probes, (int, float)) and np.isfinite(self.probes) and self.probes > 0):
            raise SettingsError("settings", f"probe spacing must be 'auto' or a finite number of metres > 0, "
                                            f"not {self.probes!r}")
        if not isinstance(self.object_rules, tuple) or not all(isinstance(r, ObjectRule) for r in self.object_rules):
            raise SettingsError("settings", "object rules must be a tuple of ObjectRule (io.gltf_settings.object_rules), "
                                            f"not {self.object_rules!r}")
        if self.light_mode not in LIGHT_MODES:
            raise SettingsError("settings", f"light mode must be one of {', '.join(LIGHT_MODES)}, not {self.light_mode!r}")
        if not (0 < self.solver_tolerance < 1):
            raise SettingsError("settings", f"solver tolerance must be in (0, 1), not {self.solver_tolerance}")

    def rays(self, name: str) -> int:
        """Rays for `name` ('ff_rays', 'gather_rays', 'emitter_samples'): override or preset."""
        v = getattr(self, name)
        return QUALITY[self.quality][name] if v is None else v

    @property
    def target(self) -> float:
        """Adaptive sampling's target relative 95% half-width: the override or the quality's (0: none)."""
        return QUALITY[self.quality]["target_error"] if self.target_error is None else float(self.target_error)

    def adaptive_budget(self, before: int) -> int:
        """The rays adaptive sampling's rounds may cast, after `before` rays: what --max-rays leaves,
        or ADAPTIVE_SHARE of them."""
        if self.max_rays is None:
            return int(ADAPTIVE_SHARE * before)
        return max(int(self.max_rays) - int(before), 0)

    @property
    def denoise_on(self) -> bool:
        return self.quality != "draft" if self.denoise is None else bool(self.denoise)

    def replace(self, **kw) -> "Settings":
        return dataclasses.replace(self, **kw)
