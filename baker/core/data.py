"""The plain data that crosses stages: frozen dataclasses of numpy arrays, one row per element.

Shapes and units are in each docstring. Indices are int32 with -1 for none. World-space
positions are float64 here (loaded and transformed exactly, so that a scene 100 km from the
origin keeps its millimetres); the ray stage recentres them and hands float32 to Embree.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Light kinds in Lights.kind, spot models in Lights.spot_model
POINT, SPOT, DIRECTIONAL = 0, 1, 2
SPOT_GLTF, SPOT_BLENDER = 0, 1


@dataclass(frozen=True)
class Materials:
    """m materials.

    names: list of m str; albedo: (m, 3) float64 linear diffuse reflectance in [0, 1];
    emission: (m, 3) float64 emitted radiance (scene emission units); double_sided: (m,) bool;
    source: (m,) int32 index of the glTF material (-1: the default material);
    albedo and emission average the material's textures over their pixels; maps: list of m
    core.materials.MaterialMaps, the factors and textures per point (None: uniform materials only).
    """

    names: list
    albedo: np.ndarray
    emission: np.ndarray
    double_sided: np.ndarray
    source: np.ndarray
    maps: list = None


@dataclass(frozen=True)
class Lights:
    """k punctual lights (KHR_lights_punctual), in world space.

    kind: (k,) int8 POINT, SPOT or DIRECTIONAL; position: (k, 3) float64 metres;
    direction: (k, 3) float64 unit, the way the light travels; intensity: (k, 3) float64,
    colour times intensity (candela for point and spot, lux for directional);
    range: (k,) float64 metres (inf: none); inner_cone, outer_cone: (k,) float64 radians;
    spot_model: (k,) int8 SPOT_GLTF (KHR_lights_punctual's recommended falloff) or SPOT_BLENDER
    (Cycles': intensity times cos of the angle off the axis, smoothstep blend).
    """

    names: list
    kind: np.ndarray
    position: np.ndarray
    direction: np.ndarray
    intensity: np.ndarray
    range: np.ndarray
    inner_cone: np.ndarray
    outer_cone: np.ndarray
    spot_model: np.ndarray = None

    def __len__(self):
        return len(self.kind)

    def subset(self, mask: np.ndarray) -> "Lights":
        """The lights where mask (k,) bool is set, in their order."""
        keep = np.flatnonzero(mask)
        return Lights(names=[self.names[i] for i in keep], kind=self.kind[keep], position=self.position[keep],
                      direction=self.direction[keep], intensity=self.intensity[keep], range=self.range[keep],
                      inner_cone=self.inner_cone[keep], outer_cone=self.outer_cone[keep],
                      spot_model=None if self.spot_model is None else self.spot_model[keep])


@dataclass(frozen=True)
class Instances:
    """p primitive instances: one glTF mesh primitive placed by one node.

    node, mesh, primitive: (p,) int32 glTF indices; first_triangle, triangle_count: (p,) int32,
    the instance's rows in Scene's triangle arrays; vertex_count: (p,) int32 vertices of the
    source primitive; world_from_object: (p, 4, 4) float64.
    """

    names: list
    node: np.ndarray
    mesh: np.ndarray
    primitive: np.ndarray
    first_triangle: np.ndarray
    triangle_count: np.ndarray
    vertex_count: np.ndarray
    world_from_object: np.ndarray
    lightmapped: np.ndarray = None
    back_of: np.ndarray = None  # (p,) int32: the front instance this one is the back face of, -1 (None: all -1)

    def __len__(self):
        return len(self.node)


@dataclass(frozen=True)
class Scene:
    """n world-space triangles with their materials, the lights and the source document.

    positions: (n, 3, 3) float64 metres, world space, corners counter-clockwise seen from the front;
    normals: (n, 3, 3) float32 unit shading normals per corner;
    geometric_normals: (n, 3) float32 unit (zero where degenerate); areas: (n,) float64 m^2;
    material: (n,) int32 into materials; instance: (n,) int32 into instances;
    corner_vertex: (n, 3) int32 source vertex index inside the instance's primitive;
    uv1: (n, 3, 2) float32 existing TEXCOORD_1 (NaN where the primitive has none);
    uv0: (n, 3, 2) float32 TEXCOORD_0 (NaN where the primitive has none);
    sky: (3,) float64 uniform sky radiance; cameras: list of dicts (name, world_from_camera);
    document: the source pygltflib.GLTF2 with its buffers as one binary blob; path: its file;
    skipped: list of {"what", "reason"} left out at load; warnings: list of str, what load found
    that the user should hear of (a material with no diffuse albedo);
    color0: (n, 3, 4) float32 linear COLOR_0 RGBA per corner, or None when no primitive has one;
    environment: a sky.Environment (radiance by direction) or None; with one, sky is unused;
    front_triangles: the first front_triangles triangles are the ray scene (None: all), the rest
    back faces of double-sided surfaces (stages.sides); twin: (n,) int32 the back copy of a front
    triangle and the front of a copy, -1 for none (None: no copies);
    lighting: core.lighting_settings.LightingSettings, issue 29's settings as io.gltf_settings read
    them (per light: mode, layer; per glTF node: lightmap, static, cast_shadows, scale, after
    inheritance and --settings' [[objects]] rules), or None (a Scene made by hand: the defaults);
    `node_settings` gives them per primitive instance.
    """

    positions: np.ndarray
    normals: np.ndarray
    geometric_normals: np.ndarray
    areas: np.ndarray
    material: np.ndarray
    instance: np.ndarray
    corner_vertex: np.ndarray
    uv1: np.ndarray
    materials: Materials
    lights: Lights
    instances: Instances
    uv0: np.ndarray
    sky: np.ndarray
    cameras: list
    document: object
    path: str
    skipped: list = field(default_factory=list)
    color0: np.ndarray = None
    environment: object = None
    front_triangles: int = None
    twin: np.ndarray = None
    warnings: list = field(default_factory=list)
    lighting: object = None

    def node_settings(self):
        """core.lighting_settings.NodeSettings per primitive instance (p rows, back copies included),
        or None when the scene carries no lighting settings (every node at the defaults)."""
        if self.lighting is None:
            return None
        return self.lighting.nodes.for_instances(self.instances.node)

    @property
    def triangle_count(self) -> int:
        return len(self.positions)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) float64 min and max corner, metres."""
        p = self.positions.reshape(-1, 3)
        if len(p) == 0:
            return np.zeros((2, 3))
        return np.stack([p.min(0), p.max(0)])

    @property
    def diagonal(self) -> float:
        b = self.bounds
        return float(max(np.linalg.norm(b[1] - b[0]), 1e-30))


@dataclass(frozen=True)
class Atlas:
    """Lightmap UVs.

    uv: (n, 3, 2) float32 lightmap uv per triangle corner, glTF convention (0, 0) at the image's
    top-left, texel (x, y) centred at ((x + 0.5) / W, (y + 0.5) / H);
    atlas: (n,) int32 atlas index per triangle (-1: not lightmapped); chart: (n,) int32 chart id,
    unique over all atlases; sizes: (a, 2) int32 width and height per atlas;
    vertex_map, indices, vertex_uv: per instance, for the export: (v',) int32 source vertex of
    each output vertex, (t, 3) int32 output triangles, (v', 2) float32 output TEXCOORD_1 (None for
    an instance that is not lightmapped);
    reused: (p,) bool, the instance kept its TEXCOORD_1; texels_per_metre: float;
    patch_group: (n,) int32 the piece of its chart a triangle belongs to, for the patches (which
    never span two): the chart xatlas made before stages.nets joined it into a net, renumbered
    unique over all atlases; equal to chart where no net joined it (nets off, a chart left alone,
    a kept TEXCOORD_1), -1 where chart is -1; footprints: the charts were packed by their
    bilinear footprints (stages.packing), so a chart's ring texel may touch another chart's
    texels and the ring fill asks whose footprint holds it (stages.lightmap.owners).
    """

    uv: np.ndarray
    atlas: np.ndarray
    chart: np.ndarray
    sizes: np.ndarray
    vertex_map: list
    indices: list
    vertex_uv: list
    reused: np.ndarray
    texels_per_metre: float
    patch_group: np.ndarray
    footprints: bool = False  # packed by footprints (stages.packing): ring texels go to the chart whose footprint holds them

    @property
    def count(self) -> int:
        return len(self.sizes)


@dataclass(frozen=True)
class Texels:
    """t covered lightmap texels, S sub-samples each.

    atlas, x, y: (t,) int32, texel (x, y) of atlas, y from the top row; triangle: (t,) int32 the
    triangle covering most of the texel; chart: (t,) int32; area: (t,) float64 m^2 of surface
    inside the texel; sample_position: (t, S, 3) float64 metres; sample_normal: (t, S, 3) float32
    unit shading normal; sample_triangle: (t, S) int32 (-1: slot empty); valid: (t,) bool, False
    where the texel lies inside geometry; lookup: (sum of W*H,) int32 texel row of each atlas
    pixel, -1 for uncovered, atlas k at offset[k] with row-major (y, x); offset: (a + 1,) int64.
    """

    atlas: np.ndarray
    x: np.ndarray
    y: np.ndarray
    triangle: np.ndarray
    chart: np.ndarray
    area: np.ndarray
    sample_position: np.ndarray
    sample_normal: np.ndarray
    sample_triangle: np.ndarray
    valid: np.ndarray
    lookup: np.ndarray
    offset: np.ndarray
    pushed: int = 0
    near_geometry: np.ndarray = None  # (t,) bool: probes met other geometry within reach (see texels)
    covered: np.ndarray = None  # (t,) bool: its samples lie in a gap narrower than about a texel (see texels)
    mixed: np.ndarray = None  # (t,) bool: its footprint straddles a gap's edge (its two sides are two rows)
    metres: np.ndarray = None  # (t,) float64 metres a texel spans on its triangle
    twin: np.ndarray = None  # (t,) int32: a mixed texel's other row (the side it does not show), -1 for none
    across: np.ndarray = None  # (t,) int32: for a texel beside a gap's edge, a neighbour of the other kind, else -1

    def __len__(self):
        return len(self.atlas)

    @property
    def shown(self) -> np.ndarray:
        """(t,) bool: the rows the lightmap images show: valid, and not a mixed texel's hidden side
        (a row that `lookup` does not name)."""
        if self.twin is None:
            return self.valid
        hidden = np.zeros(len(self.valid), bool)
        pair = self.twin >= 0
        hidden[pair] = self.twin[pair] < np.flatnonzero(pair)  # the second row of a pair is the hidden one
        return self.valid & ~hidden


@dataclass(frozen=True)
class Patches:
    """q patches, the finite elements: clusters of texels inside one chart.

    texel_patch: (t,) int32 patch of each texel; triangle_patch: (n,) int32 patch holding the
    triangle's centroid (for a hit where no texel is covered); centre: (q, 3) float64 metres;
    normal: (q, 3) float64 unit; area: (q,) float64 m^2; albedo, emission: (q, 3) float64;
    atlas, chart: (q,) int32; grid_x, grid_y: (q,) int32 the patch's cell in its atlas's patch grid;
    texel_region: (t,) int32 region of each texel: texels of one piece of a chart (Atlas.patch_group) joined through 4-neighbours
    that see each other, so that image filters (denoising) never blur light across a wall.
    """

    texel_patch: np.ndarray
    triangle_patch: np.ndarray
    centre: np.ndarray
    normal: np.ndarray
    area: np.ndarray
    albedo: np.ndarray
    emission: np.ndarray
    atlas: np.ndarray
    chart: np.ndarray
    grid_x: np.ndarray
    grid_y: np.ndarray
    texel_region: np.ndarray

    def __len__(self):
        return len(self.area)


@dataclass(frozen=True)
class FormFactors:
    """F[i, j]: the fraction of energy leaving patch i that arrives at patch j.

    matrix: (q, q) scipy.sparse.csr_matrix, float32 values, int32 indices; row_sums: (q,)
    float64, the fraction of i's rays that hit a patch front; rays: rays cast; method: name.
    """

    matrix: object
    row_sums: np.ndarray
    rays: int
    method: str


@dataclass(frozen=True)
class Solution:
    """Radiosity per patch and how the solver got there.

    radiosity: (q, 3) float64 outgoing radiance (emission units); source: (q, 3) float64 the
    right-hand side (emission plus reflected direct punctual light); history: list of
    {"seconds", "residual", "unshot"}; residual: final max-norm residual over max-norm source;
    error_bound: bound on max |B - B*| / max |B*| from the residual (see solve.py).
    """

    radiosity: np.ndarray
    source: np.ndarray
    method: str
    iterations: int
    history: list
    residual: float
    error_bound: float
    seconds: float


@dataclass(frozen=True)
class Gathered:
    """Lightmap value per texel: incident irradiance / pi (emission units).

    value: (t, 3) float64 = direct + indirect; direct, indirect: (t, 3) float64;
    std_error: (t, 3) float64 Monte Carlo standard error of value (0 where no rays are cast);
    rays: {"direct", "gather"} rays cast.
    """

    value: np.ndarray
    direct: np.ndarray
    indirect: np.ndarray
    std_error: np.ndarray
    rays: dict


@dataclass(frozen=True)
class Lightmaps:
    """Images per atlas: images: list of (H, W, 3) float32 linear, dilated into the padding;
    coverage: list of (H, W) bool, covered texels; intensity: float, the scale of the 8-bit
    encoding (MOZ_lightmap intensity)."""

    images: list
    coverage: list
    intensity: float
