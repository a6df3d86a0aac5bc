"""Adaptive sampling (issue 18): samples go where a texel's estimate is not there yet, the bake
stops when each texel's relative 95% half-width is under --target-error, and that half-width
means what it says against a converged bake."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lightbake import Settings, bake
from lightbake.core.colour import LUMINANCE
from lightbake.io.images import read_exr
from lightbake.stages import adaptive

CORNELL = Path(__file__).resolve().parents[1] / "fixtures" / "blender" / "cornell.glb"
S = Settings(resolution=64, denoise=False, seed=4)


@pytest.fixture(scope="module")
def bakes(tmp_path_factory):
    d = tmp_path_factory.mktemp("adaptive")
    return {
        "fixed": bake(CORNELL, d / "fixed.glb", S.replace(target_error=0)),
        "adaptive": bake(CORNELL, d / "adaptive.glb", S.replace(target_error=0.08, error_map=True)),
        "converged": bake(CORNELL, d / "ref.glb", S.replace(target_error=0, gather_rays=4096, emitter_samples=1024,
                                                            seed=99)),
        "folder": d,
    }


def test_the_target_is_reached_where_samples_allow_and_the_report_says_what_it_cost(bakes):
    fixed, r = bakes["fixed"], bakes["adaptive"]
    a = r.report["adaptive"]
    assert a["target_error"] == 0.08 and len(a["rounds"]) >= 2
    counts = [x["texels"] for x in a["rounds"]]
    assert counts == sorted(counts, reverse=True) and counts[-1] < counts[0]  # fewer texels each round
    assert [x["samples"] for x in a["rounds"]] == [64 * 2 ** k for k in range(len(a["rounds"]))]
    assert a["rays"] == sum(x["rays"] for x in a["rounds"]) > 0
    assert r.report["rays"]["total"] == fixed.report["rays"]["total"] + a["rays"]
    h = a["half_width"]
    before = fixed.report["adaptive"]["half_width"]
    assert "skipped" in fixed.report["adaptive"] and before["p95"] > 0.08
    # Texels stop at 16 times the samples: those still over the target are the few darkest ones.
    assert h["over_target"] < 0.05 and h["p95"] <= 0.08 * 1.05 and h["worst"] < before["worst"]


def test_samples_go_where_the_estimate_was_not_there_yet(bakes):
    fixed, r = bakes["fixed"], bakes["adaptive"]
    seen = adaptive.seen(r.texels)
    h0 = adaptive.half_width(fixed.gathered, seen)
    refined = r.report["adaptive"]["rounds"][0]["texels"]
    assert refined == int((seen & (h0 > 0.08)).sum())  # the same texels: same seed, same first pass


def test_the_half_width_covers_the_converged_value_as_a_95_percent_interval_would(bakes):
    """Against a bake with 64 times the gather rays: a texel lies within its own half-width of the
    converged value about 95% of the time (a few percent less: the reference has noise of its own,
    a quarter of the bake's at most, and some texels have too few samples for the normal
    approximation); before, an unrefined texel's looser interval covers it as often."""
    r, ref = bakes["adaptive"], bakes["converged"]
    seen = adaptive.seen(r.texels) & (ref.gathered.value.max(1) > 0)
    y, y_ref = r.gathered.value @ LUMINANCE, ref.gathered.value @ LUMINANCE
    floor = adaptive.FLOOR * y[seen].mean()
    h = adaptive.half_width(r.gathered, seen)
    covered = np.abs(y - y_ref)[seen] <= h[seen] * np.maximum(y[seen], floor)
    assert 0.88 < covered.mean() < 0.995


def test_the_error_map_holds_each_texel_s_half_width(bakes):
    r, d = bakes["adaptive"], bakes["folder"]
    assert r.report["lightmaps"][0]["error_map"] == "adaptive_error0.exr"
    img = read_exr(str(d / "adaptive_error0.exr"))
    tx = r.texels
    seen = adaptive.seen(tx)
    want = adaptive.half_width(r.gathered, seen)
    rows = np.flatnonzero(seen & (tx.atlas == 0))
    np.testing.assert_allclose(img[tx.y[rows], tx.x[rows], 0], want[rows], rtol=1e-6)
    assert np.percentile(want[seen & (r.gathered.value.max(1) > 0)], 95) == pytest.approx(
        r.report["error"]["texel_half_width"]["p95"])
