"""The command line: exit codes, one-line errors, no partial output, the default bake."""

import json
import os
import subprocess
import sys

import pytest

from lightbake.cli.main import main


def test_bake_writes_output_report_and_summary(tmp_path, capsys):
    out, rep = tmp_path / "lit.glb", tmp_path / "r.json"
    assert main(["bake", "-o", str(out), "--report", str(rep), "--quality", "draft", "--resolution", "64", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["output"] == str(out) and out.is_file()
    report = json.loads(rep.read_text())
    assert (tmp_path / report["lightmaps"][0]["path"]).is_file()
    assert summary["patches"] == report["patches"]


def test_default_bake_goes_to_lightbake_out(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["bake", "--quality", "draft", "--resolution", "32"]) == 0
    assert (tmp_path / "lightbake-out" / "cornell_box.glb").is_file()
    assert (tmp_path / "lightbake-out" / "cornell_box_lightmap0.exr").is_file()
    assert "baked" in capsys.readouterr().out


@pytest.mark.parametrize("content,needle", [(b"", "empty file"), (b"glTF\x02\x00\x00\x00", "truncated GLB"),
                                            (b"{not json", "not valid JSON")])
def test_bad_input_exits_2_with_one_line_and_no_output(tmp_path, capsys, content, needle):
    bad = tmp_path / ("bad.glb" if content.startswith(b"glTF") or not content else "bad.gltf")
    bad.write_bytes(content)
    out = tmp_path / "out" / "x.glb"
    assert main(["bake", str(bad), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and str(bad) in err[0]
    assert not out.exists()
    # Nothing at all is left behind: no EXR, no report, no temporary file.
    leftovers = list((tmp_path / "out").glob("*")) if (tmp_path / "out").exists() else []
    assert leftovers == []


def test_bad_setting_exits_2(capsys):
    assert main(["bake", "--patch-size", "0"]) == 2
    assert "patch_texels" in capsys.readouterr().err


def test_console_script_runs_without_traceback(tmp_path):
    r = subprocess.run([sys.executable, "-m", "lightbake", "bake", str(tmp_path / "missing.glb")], capture_output=True,
                       text=True, cwd=tmp_path, env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and "no such file" in r.stderr


def test_several_inputs_and_folders_one_json_line_each(tmp_path, capsys):
    import shutil

    from lightbake import fixtures
    src = tmp_path / "assets"
    (src / "sub").mkdir(parents=True)
    shutil.copy(fixtures.CORNELL_BOX, src / "a.glb")
    shutil.copy(fixtures.CORNELL_BOX, src / "sub" / "b.glb")
    (src / "broken.glb").write_bytes(b"nope")
    out = tmp_path / "out"
    code = main(["bake", str(src), "-o", str(out) + "/", "--quality", "draft", "--resolution", "32", "--json"])
    lines = [json.loads(x) for x in capsys.readouterr().out.strip().splitlines()]
    assert code == 2  # one asset was bad; the others still baked
    assert [x["ok"] for x in lines] == [True, False, True]
    assert "broken.glb" in lines[1]["error"] and lines[1]["error"].startswith("load: ")
    assert (out / "a.glb").is_file() and (out / "b.glb").is_file() and not (out / "broken.glb").exists()


def test_toml_settings_file_uses_the_flags_names(tmp_path, capsys):
    toml = tmp_path / "s.toml"
    toml.write_text('quality = "draft"\nresolution = 32\npatch-size = 8\n')
    out = tmp_path / "o.glb"
    assert main(["bake", "-o", str(out), "--settings", str(toml), "--resolution", "48", "--json"]) == 0
    rep = json.loads((tmp_path / "o.report.json").read_text())
    assert rep["settings"]["quality"] == "draft" and rep["settings"]["patch_texels"] == 8
    assert rep["settings"]["resolution"] == 48  # the command line wins over the file
    toml.write_text('qualty = "draft"\n')
    assert main(["bake", "--settings", str(toml)]) == 2
    assert "unknown setting 'qualty'" in capsys.readouterr().err


def test_info_tells_what_a_bake_would_do_without_baking(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["info", "--json"]) == 0
    facts = json.loads(capsys.readouterr().out)
    assert facts["triangles"] == 36 and facts["emissive_materials"] == 1 and facts["cameras"] == ["Camera"]
    assert facts["texels_estimate"] > 1000 and facts["rays_estimate"]["form_factors"] > 0
    assert not (tmp_path / "lightbake-out").exists()


def test_no_progress_bar_when_stderr_is_not_a_terminal(tmp_path):
    r = subprocess.run([sys.executable, "-m", "lightbake", "bake", "-o", str(tmp_path / "o.glb"), "--quality", "draft",
                        "--resolution", "32"], capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert r.returncode == 0 and "\r" not in r.stderr
