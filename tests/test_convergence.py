"""lightbake convergence: the error falls as rays rise, against a closed form, written as CSV and plot."""

import csv

from lightbake.cli.main import main
from lightbake.core.settings import Settings
from lightbake.fixtures import analytic
from lightbake.run import convergence


def test_error_falls_with_rays_against_the_furnace_closed_form(tmp_path):
    p = analytic.closed_box(tmp_path / "f.glb", 0.5, 1.0)
    pts = convergence.run(p, "2.0", tmp_path / "out", Settings(resolution=32),
                          ladder=[(16, 4, 1), (64, 16, 4), (256, 64, 16)], patch_sizes=(4,),
                          methods=("montecarlo", "hemicube"), denoise=(False, True))
    for series in ("montecarlo", "hemicube", "montecarlo + denoise"):
        errs = [q.rel_rmse for q in pts if q.series == series]
        assert errs == sorted(errs, reverse=True) and errs[-1] < 0.5 * errs[0]
        # Monte Carlo: error ~ 1 / sqrt(rays); 16x the rays gives about a quarter of the error.
        if "denoise" not in series:
            assert 0.15 < errs[-1] / errs[0] < 0.4
    plain = {q.ff_rays: q.rel_rmse for q in pts if q.series == "montecarlo"}
    den = {q.ff_rays: q.rel_rmse for q in pts if q.series == "montecarlo + denoise"}
    assert all(den[k] < plain[k] for k in plain)
    rows = list(csv.DictReader(open(tmp_path / "out" / "convergence.csv")))
    assert len(rows) == len(pts) and {"seconds", "rel_rmse", "form_factors", "denoise"} <= set(rows[0])
    assert (tmp_path / "out" / "convergence.png").stat().st_size > 1000


def test_bad_reference_is_a_clear_error(tmp_path, capsys):
    p = analytic.closed_box(tmp_path / "f.glb", 0.5, 1.0)
    assert main(["convergence", str(p), "--reference", "nope.txt", "--out", str(tmp_path / "o")]) == 2
    assert "reference" in capsys.readouterr().err
