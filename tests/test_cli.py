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
    # an on/off flag takes a TOML boolean, not a string that Python would call true
    toml.write_text('directional = "no"\n')
    assert main(["bake", "-o", str(tmp_path / "d.glb"), "--settings", str(toml)]) == 2
    assert "directional is on or off: true or false, not 'no'" in capsys.readouterr().err
    assert not list(tmp_path.glob("d*"))


def test_info_tells_what_a_bake_would_do_without_baking(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["info", "--json"]) == 0
    facts = json.loads(capsys.readouterr().out)
    assert facts["triangles"] == 36 and facts["emissive_materials"] == 1 and facts["cameras"] == ["Camera"]
    assert facts["texels_estimate"] > 1000 and facts["rays_estimate"]["form_factors"] > 0
    assert not (tmp_path / "lightbake-out").exists()
    assert "ao" not in facts["rays_estimate"]
    # the maps beyond the lightmap: their rays as their stages cast them (the texels' count times
    # their rays a texel; probes per probe of the grid)
    assert main(["info", "--json", "--ao", "0.2", "--probes", "auto", "--directional"]) == 0
    more = json.loads(capsys.readouterr().out)["rays_estimate"]
    assert more["ao"] == facts["texels_estimate"] * 256 and more["probes"] > 0 and more["directional"] > more["ao"]


def test_no_progress_bar_when_stderr_is_not_a_terminal(tmp_path):
    r = subprocess.run([sys.executable, "-m", "lightbake", "bake", "-o", str(tmp_path / "o.glb"), "--quality", "draft",
                        "--resolution", "32"], capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert r.returncode == 0 and "\r" not in r.stderr


# -- Outputs and options (issue 19, item 7) --------------------------------------------------------

def _copy_cornell(folder):
    import shutil

    from lightbake import fixtures
    folder.mkdir(parents=True, exist_ok=True)
    return shutil.copy(fixtures.CORNELL_BOX, folder / "room.glb")


def test_an_output_that_is_the_input_is_refused_and_the_input_untouched(tmp_path, capsys):
    src = _copy_cornell(tmp_path / "in")
    before = open(src, "rb").read()
    assert main(["bake", str(src), "-o", str(src)]) == 2
    err = capsys.readouterr().err
    assert "would overwrite the input itself" in err and str(src) in err and len(err.strip().splitlines()) == 1
    # a folder bake into the inputs' own folder, and a report written over the input, likewise
    assert main(["bake", str(tmp_path / "in"), "-o", str(tmp_path / "in") + "/"]) == 2
    assert main(["bake", str(src), "-o", str(tmp_path / "lit.glb"), "--report", str(src)]) == 2
    assert open(src, "rb").read() == before and sorted(p.name for p in (tmp_path / "in").iterdir()) == ["room.glb"]
    assert not (tmp_path / "lit.glb").exists()


def test_a_gltf_inputs_own_buffer_is_not_overwritten(tmp_path, capsys):
    """scene.gltf reads room.bin. A bake of it into room.gltf would write room.bin, the input's
    buffer: refused before anything is written, and the buffer untouched."""
    import pygltflib as gl
    doc = gl.GLTF2().load(str(_copy_cornell(tmp_path / "glb")))
    blob = doc.binary_blob()
    doc.buffers[0].uri = "room.bin"
    doc._glb_data = None
    (tmp_path / "room.bin").write_bytes(blob)
    doc.save_json(str(tmp_path / "scene.gltf"))
    assert main(["bake", str(tmp_path / "scene.gltf"), "-o", str(tmp_path / "room.gltf")]) == 2
    assert "would overwrite room.bin, which scene.gltf reads" in capsys.readouterr().err
    assert (tmp_path / "room.bin").read_bytes() == blob and not (tmp_path / "room.gltf").exists()


def test_two_inputs_of_one_name_into_one_folder_are_refused(tmp_path, capsys):
    a, b = _copy_cornell(tmp_path / "a"), _copy_cornell(tmp_path / "b")
    assert main(["bake", str(a), str(b), "-o", str(tmp_path / "out") + "/"]) == 2
    assert "would both be baked into" in capsys.readouterr().err
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_report_of_a_folder_is_a_clean_exit_2(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "a folder; name the report JSON" in err and "Traceback" not in err


@pytest.mark.parametrize("command", [["bake"], ["info"], ["report", "r.json"], ["convergence", "--out", "x"],
                                     ["view", "x.glb"], []])
def test_every_command_has_version_and_verbose(command, capsys):
    from lightbake import __version__
    from lightbake.cli.main import build_parser
    with pytest.raises(SystemExit) as e:
        main([*command, "--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"lightbake {__version__}"
    a = build_parser().parse_args([*command, "-v"] if command else ["-v", "bake"])
    assert a.verbose is True
    a = build_parser().parse_args(["-v", *command] if command else ["bake"])
    assert a.verbose is bool(command)  # given before the command, kept


@pytest.mark.parametrize("argv, hint", [
    (["bake", "--resolutoin", "64"], "did you mean --resolution?"),
    (["bake", "--quality", "hgih"], "did you mean 'high'?"),
    (["bkae"], "did you mean 'bake'?"),
    (["view", "x.glb", "--mode", "lightmpa"], "did you mean 'lightmap'?"),
    (["info", "--scheduler", "local:2"], "--scheduler is an option of 'lightbake bake', not of 'info'"),
])
def test_a_misspelling_suggests_the_nearest(argv, hint, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2 and hint in capsys.readouterr().err


def test_info_help_lists_only_what_info_reads(capsys):
    with pytest.raises(SystemExit):
        main(["info", "--help"])
    text = capsys.readouterr().out
    for flag in ("--resolution", "--texel-size", "--patch-size", "--quality", "--light-units", "--animated",
                 "--cache", "--threads"):
        assert flag in text
    for flag in ("--scheduler", "--lightmap-format", "--denoise", "--seams", "--relightable", "--sky", "--output",
                 "--tolerance", "--form-factors", "--max-memory", "--fallback", "--error-map", "--report"):
        assert flag not in text
    with pytest.raises(SystemExit):
        main(["bake", "--help"])
    text = capsys.readouterr().out
    assert "--scheduler" in text and "unwrap, texels and patches:" in text


def test_a_bake_settings_file_serves_info_too(tmp_path, capsys):
    toml = tmp_path / "s.toml"
    toml.write_text('quality = "draft"\nresolution = 32\nlightmap-format = "rgbm"\ndenoise = false\n')
    assert main(["info", "--settings", str(toml), "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["quality"] == "draft"


# -- Progress (issue 19, item 8) ------------------------------------------------------------------

def test_progress_within_stages_never_goes_back_and_counts_the_rays(tmp_path):
    """Each stage's count rises through its passes (the gather's direct light, then its final
    gather and adaptive rounds) and ends at its total; the form factors' count is the report's
    form-factor rays; the command line's stage bar never moves back (gather runs before and after
    the solve)."""
    import io

    from lightbake import fixtures
    from lightbake.cli.main import _progress
    from lightbake.core.settings import Settings
    from lightbake.run.bake import bake
    from lightbake.run.report import StageClock
    clock, events, line = StageClock(), [], io.StringIO()
    clock.listeners += [events.append, _progress("cornell", line)]
    r = bake(fixtures.CORNELL_BOX, tmp_path / "o.glb", Settings(resolution=64), None, clock)
    last = {}
    for e in events:
        if e.done is None:
            continue
        assert 0 <= e.done <= e.total and e.done >= last.get(e.stage, 0.0), e
        last[e.stage] = e.done
    counted = [e for e in events if e.stage == "form_factors" and e.done is not None]
    assert counted[-1].unit == "rays" and counted[-1].done == counted[-1].total == r.report["rays"]["form_factors"]
    assert {"gather", "form_factors", "solve", "lightmap"} <= set(last)
    bars = [s.split("[", 1)[1].split("]", 1)[0].count("#") for s in line.getvalue().split("\r") if "[" in s]
    assert bars == sorted(bars) and bars[-1] == len(StageClock().stages)


def test_the_first_run_after_an_install_says_the_kernels_compile_once(tmp_path):
    """With numba's cache empty (a fresh install: NUMBA_CACHE_DIR pointing at an empty folder)
    the command says the kernels compile once, before anything else; with it warm, it says
    nothing. Warm whatever ran before (alone, in a fresh process, with an empty cache too): a
    draft bake in this process first compiles every kernel module into the cache this process
    uses (or loads them from it), and the command runs with this process's environment, so it
    reads that same cache."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "empty")}
    cmd = [sys.executable, "-m", "lightbake", "bake", str(tmp_path / "missing.glb"), "-o", str(tmp_path / "o.glb")]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env)
    from lightbake.rays.compiled import COMPILE_SECONDS, kernels_cached
    assert r.returncode == 2 and f"compiles the ray kernels once (about {COMPILE_SECONDS} s" in r.stderr.splitlines()[0]
    from lightbake import fixtures
    from lightbake.core.settings import Settings
    from lightbake.run.bake import bake
    bake(fixtures.CORNELL_BOX, tmp_path / "warm.glb", Settings(quality="draft", resolution=32))
    assert kernels_cached() is True  # the draft bake reached every kernel module (kernels, raster_kernels, rtcore)
    r = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ))
    assert r.returncode == 2 and "compiles" not in r.stderr


HEAVY = ("numba", "embreex", "scipy", "OpenImageIO", "pyoidn", "xatlas", "moderngl", "pygltflib", "trimesh")


@pytest.mark.parametrize("argv", [["--help"], ["bake", "--help"], ["info", "--help"], ["view", "--help"]])
def test_the_command_line_reads_its_arguments_before_it_loads_the_baker(argv):
    """`lightbake --help` and each command's --help (argparse exits after printing it) load none of
    the baker's heavy dependencies: numba's import alone is about 0.3 s, Embree's and the stages'
    a second more (benchmarks/startup.py times them). Checked in a fresh interpreter, whose
    sys.modules is only what this import and parse loaded."""
    code = ("import sys\nimport lightbake.cli.main as m\ntry:\n    m.build_parser().parse_args(sys.argv[1:])\n"
            "except SystemExit:\n    pass\nimport lightbake\nassert callable(lightbake.Settings)\n"
            f"print(sorted({{k.split('.')[0] for k in sys.modules}} & {set(HEAVY)!r}))")
    r = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]"


def test_the_public_names_still_load_on_first_use():
    """`from lightbake import bake, Settings, BakeError` works through the package's lazy
    __getattr__, and an unknown name is still an AttributeError."""
    r = subprocess.run([sys.executable, "-c", "import sys\nfrom lightbake import bake, Settings, BakeError\n"
                        "import lightbake\nprint(bake.__module__, Settings.__module__, BakeError.__module__, "
                        "'numba' in sys.modules)\ntry:\n    lightbake.nothing\nexcept AttributeError:\n    print('ok')"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["lightbake.run.bake", "lightbake.core.settings", "lightbake.core.errors", "True", "ok"]


def test_the_command_runs_openblas_on_one_thread_unless_told():
    """The CLI sets OPENBLAS_NUM_THREADS=1 before numpy loads (OpenBLAS's threads made the solver's
    GMRES 3-6 times slower: docs/benchmarks.md), and keeps a value the caller set."""
    code = "import os\nimport lightbake.cli.main\nprint(os.environ['OPENBLAS_NUM_THREADS'])"
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    for given, want in ((None, "1"), ("3", "3")):
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           env=env if given is None else {**env, "OPENBLAS_NUM_THREADS": given})
        assert r.returncode == 0 and r.stdout.split() == [want], r.stderr
