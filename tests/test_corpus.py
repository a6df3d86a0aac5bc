"""Every malformed or unsafe input: exit status 2, one line on stderr naming the file and where in
it, no traceback, no output file (issue 6, item 1 and 2)."""

import importlib.util
import sys
from pathlib import Path

import make_corpus
import pytest

from lightbake.cli.main import main
from lightbake.core.errors import InputError
from lightbake.io import gltf_file, load


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    return make_corpus.corpus(tmp_path_factory.mktemp("corpus"))


def test_corpus_is_complete(corpus):
    assert len(corpus) >= 20


def test_every_bad_file_gives_exit_2_one_line_and_no_output(corpus, tmp_path, capsys):
    failures = []
    for path, words in corpus:
        out = tmp_path / path.stem
        code = main(["bake", str(path), "-o", str(out / "x.glb"), "--quality", "draft", "--resolution", "16"])
        err = capsys.readouterr().err.strip().splitlines()
        leftovers = list(out.glob("*")) if out.exists() else []
        ok = (code == 2 and len(err) == 1 and path.name in err[0] and "Traceback" not in err[0]
              and all(w in err[0] for w in words) and not leftovers)
        if not ok:
            failures.append((path.name, code, err, words, leftovers))
    assert not failures, "\n".join(map(str, failures))


def test_oversized_data_uri_is_refused(tmp_path, monkeypatch):
    import base64
    import json

    from lightbake.fixtures import analytic
    src = analytic.two_squares(tmp_path / "s.glb", "parallel")
    import pygltflib as gl
    doc = gl.GLTF2().load(str(src))
    blob = doc.binary_blob()
    j = json.loads(doc.to_json())
    j["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(blob).decode()
    (tmp_path / "d.gltf").write_text(json.dumps(j))
    monkeypatch.setattr(gltf_file, "MAX_DATA_URI", 64)
    with pytest.raises(InputError, match="data: URI of .* characters is over the limit"):
        load.load(tmp_path / "d.gltf")


FOUND = Path(__file__).resolve().parent / "fuzz_found"


@pytest.mark.parametrize("name, words", [
    ("meshopt_view_far_too_long.glb", "but its compressed data decode to"),  # was a MemoryError
    ("draco_decodes_to_no_points.glb", "decode to no points"),  # was a TypeError
])
def test_files_the_fuzzer_found_give_a_clean_error(name, words, tmp_path, capsys):
    """Inputs `python tests/fuzz.py --format glb` crashed the load on (mutations of the compressed
    fixtures): each is now exit 2 with one line naming the file and the problem, and no output,
    from the bake and from the viewer."""
    from lightbake.cli.main import main
    if name.startswith("meshopt") and sys.version_info < (3, 11) and importlib.util.find_spec("meshopt") is None:
        pytest.skip("meshopt has no wheel for Python 3.10 (such files are refused as needing it)")
    p = FOUND / name
    assert main(["bake", str(p), "-o", str(tmp_path / "o.glb")]) == 2
    err = capsys.readouterr().err
    assert str(p) in err and words in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not list(tmp_path.iterdir())
    if name.startswith("meshopt"):
        assert main(["view", str(p), "--screenshot", str(tmp_path / "v.png")]) == 2
        assert "Traceback" not in capsys.readouterr().err and not (tmp_path / "v.png").exists()
