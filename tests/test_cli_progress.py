"""`lightbake bake --progress json`: the machine-readable progress stream the Blender add-on reads
(issue 27): one JSON line per update on stderr, every other stderr line plain text."""

import json

from lightbake.cli.main import main
from lightbake.run.report import STAGE_NAMES

KEYS = {"input", "stage", "done", "total", "unit", "seconds_left", "elapsed"}


def _events(err: str) -> tuple:
    lines = [x for x in err.splitlines() if x.strip()]
    events = [json.loads(x) for x in lines if x.startswith("{")]
    return events, [x for x in lines if not x.startswith("{")]


def test_progress_json_is_one_event_per_line_in_stage_order(tmp_path, capsys):
    out = tmp_path / "lit.glb"
    assert main(["bake", "-o", str(out), "--quality", "draft", "--resolution", "32", "--progress", "json"]) == 0
    events, other = _events(capsys.readouterr().err)
    assert len(events) >= 5
    for e in events:
        assert set(e) == KEYS, e
        assert e["stage"] in STAGE_NAMES
        assert e["input"].endswith("cornell_box.glb")
        if e["done"] is not None:  # a count within the stage: never past its total, never negative
            assert 0 <= e["done"] <= e["total"] and e["total"] > 0
    # elapsed is the bake's clock: it never runs backwards (rounded to the millisecond)
    elapsed = [e["elapsed"] for e in events]
    assert elapsed == sorted(elapsed) and elapsed[0] < 1.0
    # a stage's start (done null) comes first, from load to export; stages are announced in the
    # pipeline's order, except gather, which runs both before and after the solve
    starts = [e["stage"] for e in events if e["done"] is None]
    assert starts[0] == "load" and starts[-1] == "export"
    order = [STAGE_NAMES.index(s) for s in starts if s != "gather"]
    assert order == sorted(order)
    assert any(e["done"] is not None and e["unit"] == "rays" for e in events)  # rays counted somewhere
    assert not any('"stage"' in x for x in other)  # no event written into another line
    assert out.is_file()


def test_without_progress_json_no_json_reaches_stderr(tmp_path, capsys):
    for mode in ("auto", "none"):  # stderr is not a terminal under pytest: no progress line either
        out = tmp_path / f"{mode}.glb"
        assert main(["bake", "-o", str(out), "--quality", "draft", "--resolution", "32", "--progress", mode]) == 0
        events, _ = _events(capsys.readouterr().err)
        assert events == []


def test_a_bad_progress_choice_is_refused_with_exit_2(tmp_path, capsys):
    try:
        code = main(["bake", "-o", str(tmp_path / "x.glb"), "--progress", "jsn"])
    except SystemExit as e:
        code = e.code
    assert code == 2
    assert "json" in capsys.readouterr().err
    assert not (tmp_path / "x.glb").exists()
