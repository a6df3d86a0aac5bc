"""A bake's working state, grouped by stage (run.bake's steps fill it in order).

`BakeState` holds what the bake was asked (`Inputs`), the tracer the ray stages share, the
warnings, and one frozen record per stage, None until its step has run. A step that revises an
earlier stage's output (the sides stage's back faces, the gather's pooled variance, the export's
padded atlas) replaces that stage's record with `dataclasses.replace`, so every field says which
stage made it. Shapes and units are the stages' own (core.data); t texels, q patches, k punctual
lights.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lightbake.core.data import FormFactors, Patches


@dataclass(frozen=True)
class Inputs:
    """What the bake was asked: input_path, output (Path), settings (core.settings.Settings),
    clock (run.report.StageClock), cluster (a dask Client or None), seeds (core.seeds.Seeds)."""

    input_path: object
    output: object
    settings: object
    clock: object
    cluster: object
    seeds: object


@dataclass(frozen=True)
class Loaded:
    """The load's outputs (after the sides stage's back faces and the --sky settings): scene
    (core.data.Scene), surface (stages.surface.Surface of it, for the ray stages), has_lights (any
    punctual light, emissive surface, sky or environment), has_emission (any emissive triangle of
    non-zero area), light_modes (run.modes.LightModes: every light of the file, realtime ones too;
    the scene holds the others only; the shadowmask lights' channels once run.modes.assign_step
    has run)."""

    scene: object
    surface: object = None
    has_lights: bool = False
    has_emission: bool = False
    light_modes: object = None


@dataclass(frozen=True)
class CacheLookups:
    """--cache's entries for this bake (run.cache): store (Cache, None without --cache), and per
    entry its key and what the cache held (None: a miss): geometry (dict: atlas, texels, patches,
    form_factors), lighting (stages.direct.DirectParts), relight (stages.relight.Bases)."""

    store: object = None
    geometry_key: str | None = None
    geometry: dict | None = None
    lighting_key: str | None = None
    lighting: object = None
    relight_key: str | None = None
    relight: object = None


@dataclass(frozen=True)
class Unwrapped:
    """The unwrap's outputs: atlas (core.data.Atlas; the export pads it for KTX2), memory (the
    run.resources estimate: {bytes, limit, terms})."""

    atlas: object
    memory: dict | None = None


@dataclass(frozen=True)
class Sampled:
    """The texels' and surface stages' outputs: texels (core.data.Texels), texel_surface
    (stages.surface's per-texel albedo and emission, None where every material is uniform or the
    texels came from the cache), texel_rays (rays the texels stage cast; 0 from the cache)."""

    texels: object
    texel_surface: object = None
    texel_rays: int = 0


@dataclass(frozen=True)
class LightingPlan:
    """What lights the bake and how, decided once before the direct light: relightable (bases kept
    apart: --relightable with something to keep apart), emissive_apart ((m,) int64 the emissive
    materials kept apart, direct.emissive_bases; empty without --relightable), emission_weights
    (materials' (n, 3) float64 emissiveFactor x strength, direct.emission_weights)."""

    relightable: bool
    emissive_apart: np.ndarray
    emission_weights: np.ndarray


@dataclass(frozen=True)
class DirectOutput:
    """The direct light's outputs: direct_light (stages.direct.Direct: (t, 3) irradiance / pi per
    texel, its variance, the gather rays' hits; the final gather replaces its variance with the
    patch-pooled one), source ((q, 3) float64 albedo x the patch mean of the direct light: the
    radiosity system's right-hand side), lightmap_direct (the Direct the lightmap's texels take:
    direct_light without the direct term of the indirect and shadowmask lights, run.modes; the same
    object where every light is baked)."""

    direct_light: object
    source: np.ndarray
    lightmap_direct: object = None


@dataclass(frozen=True)
class SolveOutput:
    """The solve's outputs: solution (core.data.Solution; after the final gather its radiosity
    includes the patches' emission), started_at (seconds since the bake started), and with
    --relightable: bases (stages.relight.Bases), bases_from_cache, direct_bases (per basis (t, 3)
    direct light, None when the bases came from the cache), weights (per basis (3,))."""

    solution: object = None
    started_at: float = 0.0
    bases: object = None
    bases_from_cache: bool = False
    direct_bases: list | None = None
    weights: list | None = None


@dataclass(frozen=True)
class PropagatedError:
    """The radiosity's Monte Carlo error carried into each texel (run.errors.propagated):
    per_texel ((t,) float64 luminance standard error), probes (random probes solved: its degrees
    of freedom), seconds."""

    per_texel: np.ndarray
    probes: int = 0
    seconds: float = 0.0


@dataclass(frozen=True)
class GatherOutput:
    """The final gather's and adaptive sampling's outputs: texel_light (core.data.Gathered, the
    lightmap's value per texel), reflected ((q, 3) the patches' reflected radiosity, B - Le),
    propagated (PropagatedError), adaptive (the report's adaptive sampling dict), half_width ((t,)
    each texel's relative 95% half-width after adaptive sampling, None when it did not run),
    half_width_total ((t,) the gather's and the propagated half-width together), done_at (seconds
    since the bake started when the ray stages ended), withheld ((t, 3) the direct light of the
    indirect and shadowmask lights, which the lightmap leaves out; None where it leaves none out)."""

    texel_light: object
    reflected: np.ndarray
    propagated: PropagatedError
    adaptive: dict | None = None
    half_width: np.ndarray | None = None
    half_width_total: np.ndarray | None = None
    done_at: float = 0.0
    withheld: np.ndarray | None = None

    def surface_value(self) -> np.ndarray:
        """(t, 3) the texels' whole irradiance / pi, every kept light's direct light in: what a
        ray that meets the surface sees reflected (the probes', the directional vectors'
        bounce); the lightmap's value where every light is baked."""
        value = self.texel_light.value
        return value if self.withheld is None else value + self.withheld


@dataclass(frozen=True)
class MapsOutput:
    """The maps beyond the lightmap (run.maps), each None unless asked for: ao
    (stages.ao.Occlusion), probes (stages.probes.Probes), directional (stages.directional.Directional;
    the seams stage replaces its images; with shadowmask lights, the shadowmask step adds their
    occlusion), shadowmask (stages.shadowmask.Shadowmask: the texels' visibility of the shadowmask
    lights with a channel, run.modes.shadowmask; None without one)."""

    ao: object = None
    probes: object = None
    directional: object = None
    shadowmask: object = None


@dataclass(frozen=True)
class Outputs:
    """The lightmap, seams and export stages' outputs: lightmaps (core.data.Lightmaps), found_seams
    (stages.seams' live seams, None when not looked for), seams (the report's seams dict, None when
    nothing was stitched), written (what the export wrote: {output, fallback, exr, ...}), layers
    (run.relightable.Layers: one lightmap per light layer, with --layers; None without)."""

    lightmaps: object = None
    found_seams: object = None
    seams: dict | None = None
    written: dict | None = None
    layers: object = None


@dataclass
class BakeState:
    """One bake's state: its inputs, the shared tracer and warnings, then each stage's record."""

    inputs: Inputs
    warnings: list = field(default_factory=list)
    tracer: object = None
    cache: CacheLookups = field(default_factory=CacheLookups)
    loaded: Loaded | None = None
    unwrapped: Unwrapped | None = None
    sampled: Sampled | None = None
    patches: Patches | None = None
    lighting: LightingPlan | None = None
    direct: DirectOutput | None = None
    form_factors: FormFactors | None = None
    solved: SolveOutput = field(default_factory=SolveOutput)
    gathered: GatherOutput | None = None
    maps: MapsOutput = field(default_factory=MapsOutput)
    outputs: Outputs = field(default_factory=Outputs)

    # The records' most read fields, for the steps' and the report's brevity (read-only).
    @property
    def settings(self):
        return self.inputs.settings

    @property
    def scene(self):
        return self.loaded.scene

    @property
    def atlas(self):
        return self.unwrapped.atlas

    @property
    def texels(self):
        return self.sampled.texels
