"""Light trapped in thin gaps stays there (issue 18): a Blender room lit by an emissive plane
0.1 mm, 1 mm and 1 cm under its ceiling (fixtures/blender/gaps, made by
fixtures/blender/gaps.py), against Cycles bakes of the same files.

The plane is doubleSided (Blender's default material), so it emits into the gap above it too, as
glTF and Cycles agree. Before texels in gaps were kept apart, a patch across the plane's edge
spread the gap's light over the ceiling the room sees: the walls and floor came out 16-20% too
bright (22-23% in the issue's first measurement).

Tolerances: the room's mean (walls and floor) over some 9,000 texels varies by about 0.2% from
seed to seed (python tests/test_gaps.py prints it), Cycles' 1024 samples by well under 0.1%;
1% is the issue's target. What leaves a gap is the light within a few gap heights of its edge,
well inside a texel at the default resolution (1.8 cm texels): the bake lets out a little more
than Cycles, 0.3 to 0.6% of the room's light at 0.1 and 1 mm, 1.4% at 1 cm (0.6 to 2.2% from 224
to 384 texels, 0.4% at 1024), so the 1 cm case is held to 2%.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lightbake import Settings, bake

GAPS = Path(__file__).resolve().parents[1] / "fixtures" / "blender" / "gaps"
ROOM = ("Floor", "Back", "Left", "Right")


def room_mean(result) -> float:
    """Mean over the walls and floor of each one's area-weighted mean lightmap (green)."""
    means = []
    for name in ROOM:
        rows = result.texels_of(name)
        w = result.texels.area[rows]
        means.append(float((w * result.gathered.value[rows, 1]).sum() / w.sum()))
    return float(np.mean(means))


def cycles_room_mean(label: str, kind: str) -> float:
    surfaces = json.loads((GAPS / f"gap_{label}_{kind}_cycles.json").read_text())["surfaces"]
    return float(np.mean([surfaces[n]["mean"][1] for n in ROOM]))


@pytest.fixture(scope="module")
def bakes(tmp_path_factory):
    out = {}
    d = tmp_path_factory.mktemp("gaps")
    for label in ("0.1mm", "1mm", "10mm"):
        for kind in ("double", "single"):
            out[label, kind] = bake(GAPS / f"gap_{label}_{kind}.glb", d / f"{label}_{kind}.glb", Settings())
    return out


@pytest.mark.parametrize("label", ["0.1mm", "1mm"])
def test_a_near_contact_lamp_lights_the_room_as_cycles_does(bakes, label):
    double, single = room_mean(bakes[label, "double"]), room_mean(bakes[label, "single"])
    assert abs(double / cycles_room_mean(label, "double") - 1) < 0.01
    assert abs(single / cycles_room_mean(label, "single") - 1) < 0.01
    # Cycles: the gap keeps its light, under 1% more with the back emitting too (0.09% at 0.1 mm,
    # 0.82% at 1 mm). The bake lets out 0.3% and 1.4% (at 1 mm, the light leaving a gap under a
    # twentieth of a texel high comes from within a texel of its edge; 0.9% at 1024 texels).
    assert cycles_room_mean(label, "double") / cycles_room_mean(label, "single") < 1.01
    assert abs(double / single - 1) < {"0.1mm": 0.01, "1mm": 0.02}[label]


def test_a_centimetre_gap_lets_out_what_cycles_lets_out(bakes):
    """At 1 cm the gap does let light out: Cycles' room is 8% brighter with the plane's back
    emitting. The bake follows it, within the discretisation error of a gap under a texel wide."""
    double, single = room_mean(bakes["10mm", "double"]), room_mean(bakes["10mm", "single"])
    cycles_double, cycles_single = cycles_room_mean("10mm", "double"), cycles_room_mean("10mm", "single")
    assert cycles_double / cycles_single > 1.05
    assert abs(single / cycles_single - 1) < 0.01
    assert abs(double / cycles_double - 1) < 0.02


def test_texels_in_the_gap_are_kept_apart(bakes):
    """The ceiling above the plane and the plane's top are in the gap; no patch and no denoising
    region holds both gap and room texels; a texel across the plane's edge is two rows."""
    r = bakes["1mm", "double"]
    tx, pt = r.texels, r.patches
    ceiling = r.texels_of("Ceiling")
    p = tx.sample_position[ceiling, np.argmax(tx.sample_triangle[ceiling] >= 0, 1)]
    inside = (np.abs(p[:, 0]) < 0.29) & (np.abs(p[:, 2]) < 0.29)  # under the 0.6 m plane (glTF's x, z)
    outside = (np.abs(p[:, 0]) > 0.31) | (np.abs(p[:, 2]) > 0.31)
    assert tx.covered[ceiling[inside]].all() and not tx.covered[ceiling[outside]].any()
    assert tx.covered[r.texels_of("Lamp", "back")].all() and not tx.covered[r.texels_of("Lamp")].any()
    for labels in (pt.texel_patch, pt.texel_region):
        kinds = np.zeros(labels.max() + 1, int)
        np.add.at(kinds, labels, np.where(tx.covered, 1, 1 << 16))
        assert not ((kinds % (1 << 16) > 0) & (kinds >> 16 > 0)).any()
    # A texel whose samples lie on both sides is two rows; one whose samples all lie on one side
    # but which borders the other kind names that neighbour (across), for the hits on its far side.
    pairs = np.flatnonzero(tx.twin >= 0)
    beside = np.flatnonzero(tx.across >= 0)
    assert len(pairs) + len(beside) > 0 and (tx.twin[tx.twin[pairs]] == pairs).all()
    assert (tx.covered[beside] != tx.covered[tx.across[beside]]).all() and (tx.twin[beside] < 0).all()
    assert (tx.chart[beside] == tx.chart[tx.across[beside]]).all()
    edge = ceiling[inside | outside]
    assert (tx.across[edge] >= 0).sum() + (tx.twin[edge] >= 0).sum() > 0
    assert (tx.covered[pairs] != tx.covered[tx.twin[pairs]]).all()
    assert tx.shown.sum() == tx.valid.sum() - len(pairs) // 2
    np.testing.assert_allclose(tx.area.sum(), r.scene.areas[r.scene.areas > 0].sum(), rtol=1e-9)


if __name__ == "__main__":  # the room's mean, seed to seed, against Cycles
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        for label in ("0.1mm", "1mm", "10mm"):
            ratios = [room_mean(bake(GAPS / f"gap_{label}_double.glb", Path(tmp) / "o.glb", Settings(seed=s)))
                      / cycles_room_mean(label, "double") for s in range(4)]
            print(f"{label}: lightbake / Cycles {np.round(ratios, 4)} (spread {np.ptp(ratios):.4f})")
