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
    """Against a bake with 64 times the gather rays (another seed): the difference of the two is
    within the two bakes' total 95% half-widths combined, sqrt(a^2 + a_ref^2) (absolute: the
    relative half-width times max(Y, FLOOR x the mean), report error.texel_half_width_total: the
    gather's Monte Carlo error and the radiosity's propagated error, which the reference has as
    much of as the bake, its form factors and patches being as many), 95% of the time. The count
    is the patches among the texels (a patch's texels share a pooled variance and their patches'
    radiosity error: tests/test_coverage.py), the band binomial at probability 0.999 for it. With
    the half-widths scaled by 0.8 or 1.25 it fails."""
    from scipy.stats import binom
    r, ref = bakes["adaptive"], bakes["converged"]
    seen = adaptive.seen(r.texels) & (ref.gathered.value.max(1) > 0)
    y, y_ref = r.gathered.value @ LUMINANCE, ref.gathered.value @ LUMINANCE
    a = r.half_width_total * np.maximum(y, adaptive.FLOOR * y[seen].mean())
    a_ref = ref.half_width_total * np.maximum(y_ref, adaptive.FLOOR * y_ref[seen].mean())
    covered = np.abs(y - y_ref)[seen] <= np.hypot(a, a_ref)[seen]
    n = len(np.unique(r.patches.texel_patch[seen]))
    lo, hi = binom.ppf(0.0005, n, 0.95) / n, binom.ppf(0.9995, n, 0.95) / n
    assert n > 100 and lo <= covered.mean() <= hi, (covered.mean(), lo, hi, n)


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
