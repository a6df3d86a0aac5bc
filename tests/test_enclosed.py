"""Lights shut in by their own fixture (stages.enclosed): a spot on the tip of its closed lamp cone,
a fixture larger than the NEAR distance, and the lights near geometry (not in it) that must not be
warned of."""

import numpy as np

from lightbake import fixtures
from lightbake.fixtures import analytic
from lightbake.fixtures import make_materials as mm
from lightbake.io import gltfdoc, load
from lightbake.rays.tracer import Tracer
from lightbake.stages import enclosed, surface


def _warnings(path):
    s = load.load(path)
    t = Tracer(s, 1, surface=surface.Surface(s))
    try:
        return enclosed.enclosed_lights(s, t)
    finally:
        t.close()


def test_a_spot_on_the_apex_of_its_closed_lamp_cone_is_warned_of_by_name():
    """fixtures/blender/apex_spot.glb (Blender 3.4): the spot sits exactly on the cone's tip vertex,
    pointing down at its cap 0.5 m below, so every ray of its cone meets the cap from inside. From
    the vertex itself the rays met the side faces at distance 1e-10 on their outside and the light
    seemed free. A spot and a point light 1 cm under the ceiling are near a surface, not in one."""
    w = _warnings(fixtures.path("blender/apex_spot.glb"))
    assert len(w) == 1, w
    assert "light 'Apex spot'" in w[0] and "node 'Lamp'" in w[0] and "100% of its rays stop" in w[0]
    assert "Ceiling" not in w[0]


def _box_scene(path, lo, hi, light, floor_half, cone=None):
    """A closed box [lo, hi] of outward-facing double-sided quads (one mesh, so one node), a floor
    of half-width floor_half at y = 0, and a light at `light` (a spot pointing along cone[0] with
    outer angle cone[1], else a point light)."""
    def build(doc, blob):
        grey = gltfdoc.add_material(doc, "grey", (0.5, 0.5, 0.5, 1), double_sided=True)
        faces = list(analytic.box_faces(lo, hi, inward=False).values())
        p, n, uv, idx = zip(*(mm.quad(c) for c in faces))
        idx = np.concatenate([i + 4 * k for k, i in enumerate(idx)])
        gltfdoc.add_node(doc, "Shade", gltfdoc.add_mesh(blob, "Shade", np.concatenate(p), idx, grey, np.concatenate(n),
                                                        np.concatenate(uv)))
        f = floor_half
        mm.add_quad(doc, blob, "floor", [[-f, 0, f], [f, 0, f], [f, 0, -f], [-f, 0, -f]], grey)
        if cone is None:
            mm.add_lights(doc, [({"type": "point", "intensity": 5.0, "name": "Lamp light"}, {"translation": list(light)})])
        else:
            d = np.asarray(cone[0], float) / np.linalg.norm(cone[0])
            # a node's spot points down its -Z: rotate -Z onto d (the shortest arc, as a quaternion)
            axis = np.cross([0, 0, -1.0], d)
            w = 1 + float(np.dot([0, 0, -1.0], d))
            q = np.append(axis, w) / np.linalg.norm(np.append(axis, w))
            mm.add_lights(doc, [({"type": "spot", "intensity": 5.0, "name": "Lamp light",
                                  "spot": {"innerConeAngle": 0.0, "outerConeAngle": cone[1]}},
                                 {"translation": list(light), "rotation": q.tolist()})])
    return mm.write(build, path)


def test_a_spot_on_a_corner_of_its_closed_box_pointing_in_is_warned_of(tmp_path):
    """The apex case made in code: a spot exactly on a corner vertex of a closed 0.4 m box, its 20
    degree cone along the box's diagonal into it. Every ray's first real hit is a far face's inside;
    from the vertex itself the three faces through it are met at distance 0."""
    path = _box_scene(tmp_path / "corner.glb", (0.8, 1.0, 0.8), (1.2, 1.4, 1.2), (0.8, 1.0, 0.8), 3.0,
                      cone=((1, 1, 1), np.radians(20)))
    w = _warnings(path)
    assert len(w) == 1 and "light 'Lamp light'" in w[0] and "node 'Shade'" in w[0], w


def test_a_fixture_wider_than_near_is_warned_of_but_a_building_round_the_light_is_not(tmp_path):
    """A 4 m closed double-sided box round a point light, on a 40 m floor: its walls are 2 to 3.5 m
    from the light, beyond NEAR (0.05 of the 57 m diagonal: 2.8 m), but the box is small beside the
    scene (its 6.9 m diagonal under FIXTURE's 14 m), so there is a scene outside it that the light
    cannot reach. The same box with the floor inside it is the building itself: not warned of."""
    lo, hi, light = (-2.0, 0.5, -2.0), (2.0, 4.5, 2.0), (0.0, 2.5, 0.0)
    w = _warnings(_box_scene(tmp_path / "fixture.glb", lo, hi, light, 20.0))
    assert len(w) == 1 and "light 'Lamp light'" in w[0] and "node 'Shade'" in w[0], w
    assert _warnings(_box_scene(tmp_path / "building.glb", lo, hi, light, 1.9)) == []
