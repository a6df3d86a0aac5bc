"""Shadowmask channel assignment (stages.shadowmask_channels): reach, the overlap graph, and at
most four channels with no two overlapping lights sharing one."""

from pathlib import Path

import numpy as np
import pytest

from lightbake.core.data import DIRECTIONAL, POINT, SPOT, Lights
from lightbake.core.lighting_settings import SHADOWMASK
from lightbake.io.gltf_settings import read_lighting_settings
from lightbake.io.load import load
from lightbake.rays.tracer import Tracer
from lightbake.stages import surface
from lightbake.stages.shadowmask_channels import (
    CHANNELS,
    _sector_distance,
    assign_channels,
    farthest_lit_distance,
    reach_radius,
)

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "blender" / "modes.glb"
BOX = (np.array([-10.0, -10.0, -10.0]), np.array([10.0, 10.0, 10.0]))


def _lights(rows):
    """rows: (name, kind, position, direction, intensity, range, outer cone)."""
    k = len(rows)
    cols = list(zip(*rows)) if rows else [[]] * 7
    return Lights(names=list(cols[0]), kind=np.asarray(cols[1], np.int8),
                  position=np.asarray(cols[2], np.float64).reshape(k, 3),
                  direction=np.asarray(cols[3], np.float64).reshape(k, 3),
                  intensity=np.repeat(np.asarray(cols[4], np.float64)[:, None], 3, 1),
                  range=np.asarray(cols[5], np.float64), inner_cone=np.zeros(k),
                  outer_cone=np.asarray(cols[6], np.float64))


def _point(name, position, intensity=10.0, range=np.inf):
    return (name, POINT, position, (0, 0, -1), intensity, range, np.pi / 4)


def _spot(name, position, direction, cone, intensity=10.0, range=np.inf):
    d = np.asarray(direction, np.float64)
    return (name, SPOT, position, d / np.linalg.norm(d), intensity, range, cone)


def _inside(lights, reach, points):
    """(k, m) bool: point m is within light k's reach (exact membership, the module's definition)."""
    v = points[None] - lights.position[:, None]
    d = np.linalg.norm(v, axis=2)
    inside = d <= reach[:, None]
    cos = (v * lights.direction[:, None]).sum(2) / np.maximum(d, 1e-300)
    spot = (lights.kind == SPOT)[:, None]
    inside &= ~spot | (cos >= np.cos(lights.outer_cone)[:, None])
    inside |= (lights.kind == DIRECTIONAL)[:, None]
    return inside


def _random_lights(rng, k):
    rows = []
    for i in range(k):
        kind = rng.choice([POINT, POINT, SPOT, SPOT, DIRECTIONAL if i % 7 == 0 else POINT])
        p = rng.uniform(-9, 9, 3)
        if kind == SPOT:
            unbounded = rng.uniform() < 0.25  # a cone with no range: its reach is the cone alone
            rows.append(_spot(f"s{i}", p, rng.normal(size=3), rng.uniform(0.1, 2.5), rng.uniform(1, 100),
                              np.inf if unbounded else rng.uniform(1, 6)))
        elif kind == POINT:
            rows.append(_point(f"p{i}", p, rng.uniform(1, 100), rng.uniform(1, 6)))
        else:
            rows.append((f"d{i}", DIRECTIONAL, p, (0, 0, -1), 3.0, np.inf, np.pi / 4))
    return _lights(rows)


@pytest.mark.parametrize("seed", range(6))
def test_no_two_overlapping_lights_share_a_channel_and_overlap_is_never_missed(seed):
    """Random point, spot and directional lights with ranges: (1) overlapping lights get different
    channels; (2) the overlap graph is conservative: any two lights whose reaches share one of
    60,000 random points of the box (membership tested exactly) are marked overlapping."""
    rng = np.random.default_rng(seed)
    lights = _random_lights(rng, 14)
    result, warnings = assign_channels(lights, BOX)
    c = result.channel
    both = (c[:, None] >= 0) & (c[None, :] >= 0)
    assert not np.any(result.overlaps & both & (c[:, None] == c[None, :]))
    assert np.all((c >= -1) & (c < CHANNELS))
    assert len(warnings) == int((c < 0).sum())
    points = rng.uniform(-10, 10, (60000, 3))
    inside = _inside(lights, result.reach, points)
    shared = (inside.astype(np.int32) @ inside.T.astype(np.int32)) > 0
    np.fill_diagonal(shared, False)
    assert not np.any(shared & ~result.overlaps), np.argwhere(shared & ~result.overlaps)
    again, _ = assign_channels(lights, BOX)
    assert np.array_equal(again.channel, c)  # deterministic


def test_five_mutually_overlapping_lights_the_dimmest_falls_back_with_its_name():
    rows = [_point(f"Lamp {i}", (0.1 * i, 0, 0), intensity=50.0 - i, range=2.0) for i in range(4)]
    rows.insert(2, _point("Dim lamp", (0.05, 0.1, 0), intensity=1.0, range=2.0))
    result, warnings = assign_channels(_lights(rows), BOX)
    assert result.overlaps.sum() == 5 * 4
    assert list(result.channel) == [0, 1, -1, 2, 3]
    assert list(result.fell_back) == [False, False, True, False, False]
    assert len(warnings) == 1 and "'Dim lamp' falls back to baked" in warnings[0]
    assert all(repr(f"Lamp {i}") in warnings[0] for i in range(4))


def test_disjoint_lights_reuse_channels_and_a_chain_alternates():
    far = [_point(f"far{i}", (-9 + 3.0 * i, 0, 0), range=1.0) for i in range(7)]
    result, warnings = assign_channels(_lights(far), BOX)
    assert not result.overlaps.any() and list(result.channel) == [0] * 7 and warnings == []
    # A chain: each light 1.5 m from the next, reach 1 m: only neighbours overlap; two channels do.
    chain = [_point(f"c{i}", (-9 + 1.5 * i, 0, 0), range=1.0) for i in range(10)]
    result, _ = assign_channels(_lights(chain), BOX)
    assert result.overlaps.sum() == 2 * 9
    assert set(result.channel.tolist()) == {0, 1}
    assert np.all(result.channel[:-1] != result.channel[1:])


def test_reach_is_the_range_or_the_farthest_lit_surface():
    """The reach is the farthest surface a light meets first, capped by its range; a directional
    light reaches everything, a light of zero intensity nothing; without the distances, the range
    alone (unbounded without one)."""
    lights = _lights([_point("a", (0, 0, 1)), _point("b", (0, 0, 1), range=5.0), _point("c", (0, 0, 1), range=50.0),
                      ("sun", DIRECTIONAL, (0, 0, 0), (0, 0, -1), 3.0, np.inf, 0.0), _point("off", (0, 0, 1), intensity=0)])
    farthest = np.array([8.0, 8.0, 8.0, np.inf, 8.0])
    assert list(reach_radius(lights, farthest)) == [8.0, 5.0, 8.0, np.inf, 0.0]
    assert list(reach_radius(lights, None)) == [np.inf, 5.0, 50.0, np.inf, 0.0]


def test_spot_cones_and_bounds():
    """Two spots 0.2 m apart facing away from each other do not overlap (their balls would);
    a spot aimed at a point light's ball does; a light whose reach misses the box overlaps nothing,
    and a directional light overlaps every light inside."""
    rows = [_spot("left", (-0.1, 0, 0), (-1, 0, 0), 0.4, range=3.0), _spot("right", (0.1, 0, 0), (1, 0, 0), 0.4, range=3.0),
            _point("ahead", (4.0, 0, 0), range=1.5), _point("outside", (30, 0, 0), range=2.0),
            ("sun", DIRECTIONAL, (0, 0, 0), (0, 0, -1), 3.0, np.inf, 0.0)]
    result, _ = assign_channels(_lights(rows), BOX)
    o = result.overlaps
    assert not o[0, 1] and not o[0, 2] and o[1, 2]
    assert not result.in_bounds[3] and not o[3].any()
    assert o[4, [0, 1, 2]].all() and not o[4, 3]


def test_sector_distance_matches_a_dense_sampling_of_the_sector():
    """The distance from points to a spherical sector, against the nearest of 200,000 points
    sampled inside it (the sampling's spacing, about (volume / n)^(1/3) ~ 0.02 m here, bounds
    how far the sampled nearest can be above the exact one)."""
    rng = np.random.default_rng(3)
    apex, axis = np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    for angle in (0.3, 1.0, 2.0):
        radius = 1.0
        pts = rng.normal(size=(600000, 3))
        pts = pts / np.linalg.norm(pts, axis=1, keepdims=True) * radius * rng.uniform(0, 1, (600000, 1)) ** (1 / 3)
        cos = pts[:, 2] / np.maximum(np.linalg.norm(pts, axis=1), 1e-300)
        pts = pts[cos >= np.cos(angle)][:200000]
        for q in rng.uniform(-2, 2, (20, 3)):
            exact = _sector_distance(q, apex, axis, angle, radius)
            sampled = np.linalg.norm(pts - q, axis=1).min()
            assert exact <= sampled + 1e-12 and sampled - exact < 0.05, (angle, q, exact, sampled)


def test_a_lamp_reaches_the_walls_round_it_and_no_further(tmp_path):
    """analytic.two_rooms: a lamp at (0.5, 0.6, 0.5) in room A (1 x 1 x 1 m), an inner wall at
    x = 1 to 1.01, room B beyond. Its farthest first hit is a corner of room A, 0.927 m away
    (sqrt(0.5^2 + 0.6^2 + 0.5^2)); the 4,096 rays' spiral spacing (0.055 rad) comes within a few
    percent of the corner and never past it, nor into room B. A spot aimed at the floor (cone
    0.3 rad) reaches the floor within its cone: 0.6 / cos(0.3) at most, 0.6 at least. A lamp with
    no surface anywhere in its cone (a spot aimed out of an open box) reaches 0; a directional
    light, everything."""
    from lightbake.fixtures import analytic
    path = analytic.two_rooms(tmp_path / "rooms.glb")
    scene = load(path)
    tracer = Tracer(scene, 1, 1 << 16, surface.Surface(scene), 0)
    try:
        lights = _lights([_point("lamp", (0.5, 0.6, 0.5)), _spot("down", (0.5, 0.6, 0.5), (0, -1, 0), 0.3),
                          _spot("out", (0.5, 0.6, 0.5), (0, -1, 0), 0.3),
                          ("sun", DIRECTIONAL, (0, 0, 0), (0, 0, -1), 3.0, np.inf, 0.0)])
        lights.position[2] = (0.5, -0.5, 0.5)  # under the building's floor, aimed down: nothing below
        far = farthest_lit_distance(lights, tracer, scene.diagonal)
    finally:
        tracer.close()
    corner = np.sqrt(0.5 ** 2 + 0.6 ** 2 + 0.5 ** 2)
    assert 0.95 * corner <= far[0] <= corner + 1e-6
    assert 0.6 <= far[1] <= 0.6 / np.cos(0.3) + 1e-6
    assert far[2] == 0.0 and far[3] == np.inf


def test_a_lamp_in_its_shade_and_a_bulb_under_the_ceiling(tmp_path):
    """fixtures/blender/apex_spot.glb: a spot on the tip of its closed cone shade (1, 2, 0), a
    ceiling spot 1 cm under the ceiling at (-1, 2.99, -1) aimed down, a bulb 1 cm under the
    ceiling at (-1, 2.99, 1). The shut-in spot reaches its shade (under 0.6 m); the bulb, though
    brightest on the ceiling right above it, lights the whole room, and so overlaps the ceiling
    spot: they must not share a channel (they did when the reach was 16 x the nearest surface:
    the bulb's was 16 cm). The shade's spot and the ceiling spot's cone are apart: they share a
    channel; the bulb, overlapping both, has the other."""
    path = Path(__file__).resolve().parents[1] / "fixtures" / "blender" / "apex_spot.glb"
    scene = load(path)
    tracer = Tracer(scene, 1, 1 << 16, surface.Surface(scene), 0)
    try:
        far = farthest_lit_distance(scene.lights, tracer, scene.diagonal)
    finally:
        tracer.close()
    assert scene.lights.names == ["Apex spot", "Ceiling spot", "Ceiling bulb"]
    assert far[0] < 0.6 and far[1] > 2.9 and far[2] > 3.0
    result, warnings = assign_channels(scene.lights, tuple(scene.bounds), far)
    assert warnings == [] and result.overlaps[1, 2] and result.overlaps[0, 2] and not result.overlaps[0, 1]
    assert result.channel[0] == result.channel[1] != result.channel[2]


def test_an_unbounded_spot_reaches_its_cone_only():
    rows = [_spot("up", (0, 0, 0), (0, 0, 1), 0.3), _point("below", (0, 0, -2), range=1.0), _point("above", (0, 0, 8), range=1.0),
            _point("beside", (3, 0, 3), range=1.0)]
    result, _ = assign_channels(_lights(rows), BOX)
    assert result.reach[0] == np.inf
    assert list(result.overlaps[0]) == [False, False, True, False]  # 3 m off the axis at 3 m up: outside 0.3 rad


def test_the_fixture_room_ceiling_lamp_reaches_its_room():
    """modes.glb's shadowmask light, the ceiling lamp 0.3 m under the ceiling of a 4 x 4 x 2.5 m
    room: its reach is the farthest point of the room its rays meet, no farther than the room's
    farthest corner from it and at least the floor below it; it gets channel 0."""
    scene = load(FIXTURE)
    settings, _ = read_lighting_settings(scene.document, FIXTURE)
    lights = scene.lights.subset(settings.lights.mode == SHADOWMASK)
    assert lights.names == ["Ceiling lamp"]
    tracer = Tracer(scene, 1, 1 << 16, surface.Surface(scene), 0)
    try:
        far = farthest_lit_distance(lights, tracer, scene.diagonal)
    finally:
        tracer.close()
    corners = scene.positions.reshape(-1, 3)
    farthest_corner = np.linalg.norm(corners - lights.position[0], axis=1).max()
    below = lights.position[0][1] - corners[:, 1].min()
    assert below <= far[0] <= farthest_corner + 1e-6
    result, warnings = assign_channels(lights, tuple(scene.bounds), far)
    assert list(result.channel) == [0] and warnings == [] and result.reach[0] == far[0]
