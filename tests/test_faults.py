"""Faults: interrupted bakes and unwritable outputs leave nothing behind (issue 6, item 4)."""

import ctypes
import errno
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from lightbake import fixtures
from lightbake.cli.main import main
from lightbake.core import errors
from lightbake.core.errors import OutputError, Terminated
from lightbake.core.settings import Settings
from lightbake.io import export
from lightbake.run.bake import bake
from lightbake.stages import lightmap

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
@pytest.mark.parametrize("after", [1.0, 2.5])
def test_signal_in_the_middle_leaves_no_output_and_no_temporary_file(tmp_path, sig, code, after):
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    p = subprocess.Popen([sys.executable, "-m", "lightbake", "bake", str(fixtures.CORNELL_BOX), "-o", str(out / "c.glb"),
                          "--quality", "high", "--resolution", "256"], cwd=ROOT, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(after)
    if p.poll() is not None:
        pytest.skip("the bake finished before the signal")
    p.send_signal(sig)
    _, err = p.communicate(timeout=120)
    assert p.returncode == code, err
    assert "Traceback" not in err and "nothing was written" in err
    assert not out.exists() or list(out.iterdir()) == []


@pytest.mark.parametrize("exc,code", [(KeyboardInterrupt, 130), (Terminated, 143)])
def test_a_signal_swallowed_where_it_landed_still_stops_the_bake(tmp_path, monkeypatch, capsys, exc, code):
    # A signal arriving inside a ctypes callback (numba's compiler calls llvmlite's object cache
    # through one) has its exception printed as 'Exception ignored' and dropped; the bake went on
    # and wrote its output with status 0. The signal is noted, and the next stage boundary raises it.
    real = lightmap.lightmaps

    def swallowing(*args, **kw):
        out = real(*args, **kw)
        ctypes.CFUNCTYPE(None)(lambda: errors.raise_for_signal(exc))()  # the signal lands in a callback
        return out
    monkeypatch.setattr(lightmap, "lightmaps", swallowing)
    out = tmp_path / "out"
    assert main(["bake", str(fixtures.CORNELL_BOX), "-o", str(out / "c.glb"), "--quality", "draft",
                 "--resolution", "32"]) == code
    err = capsys.readouterr().err
    assert "nothing was written" in err and "Traceback" not in err and "Exception ignored" not in err
    assert not out.exists() or list(out.iterdir()) == []
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # the CLI put back the handlers


def test_a_signal_during_an_import_is_raised_at_the_next_stage(tmp_path, monkeypatch):
    # The first second of a bake is mostly imports; a signal landing in one is kept for the next
    # stage boundary instead of unwinding the import (see errors.raise_for_signal).
    (tmp_path / "slow_module.py").write_text(
        "import sys\nfrom lightbake.core import errors\nerrors.raise_for_signal(KeyboardInterrupt, sys._getframe())\nDONE = True\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    errors.clear_pending()
    try:
        import slow_module
        assert slow_module.DONE
        with pytest.raises(KeyboardInterrupt):
            bake(fixtures.CORNELL_BOX, tmp_path / "o.glb", Settings(quality="draft", resolution=16))
        assert not (tmp_path / "o.glb").exists()
    finally:
        errors.clear_pending()
        sys.modules.pop("slow_module", None)



def test_a_signal_inside_numbas_compiler_is_raised_at_the_next_ray_count(tmp_path):
    # A signal landing in numba's or llvmlite's Python code (compiling or loading a kernel) is not
    # raised there: unwinding it leaves LLVM's objects half made, and the process crashed at exit
    # with SIGSEGV (status -11 instead of 143, once in a CI run). The tracer raises it as soon as it
    # counts rays on the main thread.
    from lightbake.io import load
    from lightbake.rays.tracer import Tracer
    compiler = compile("import sys\nframe = sys._getframe()\n", str(tmp_path / "numba" / "core" / "compiler.py"), "exec")
    space = {}
    exec(compiler, space)
    errors.clear_pending()
    try:
        errors.raise_for_signal(Terminated, space["frame"])  # noted, not raised
        tracer = Tracer(load.load(fixtures.CORNELL_BOX))
        with pytest.raises(Terminated):
            tracer.count(1)
        with pytest.raises(Terminated):  # and map_blocks, between blocks
            list(tracer.map_blocks(lambda item: item, [1, 2]))
    finally:
        errors.clear_pending()
    with pytest.raises(KeyboardInterrupt):  # in lightbake's own code it is raised where it lands
        errors.raise_for_signal(KeyboardInterrupt, sys._getframe())
    errors.clear_pending()


_CTRL_C_IN_IMPORT = """
import runpy, sys
class CtrlC:  # Ctrl-C lands while the CLI's modules load
    def find_spec(self, name, path=None, target=None):
        if name == "lightbake.viewer.scene":
            raise KeyboardInterrupt
sys.meta_path.insert(0, CtrlC())
sys.argv = ["lightbake", "bake", sys.argv[1], "-o", sys.argv[2]]
runpy.run_module("lightbake.cli.main", run_name="__main__", alter_sys=True)
"""


def test_ctrl_c_while_the_cli_loads_ends_quietly(tmp_path):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    out = tmp_path / "c.glb"
    p = subprocess.run([sys.executable, "-c", _CTRL_C_IN_IMPORT, str(fixtures.CORNELL_BOX), str(out)], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 130, p.stderr
    assert "interrupted; nothing was written" in p.stderr and "Traceback" not in p.stderr
    assert not out.exists()


def test_a_signal_ignored_by_the_parent_stays_ignored(tmp_path):
    # `lightbake bake ... &` in a script: the shell ignores SIGINT in its background jobs, so that
    # the script's Ctrl-C does not stop them; the CLI must not put a handler back.
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    out = tmp_path / "c.glb"
    p = subprocess.Popen([sys.executable, "-m", "lightbake", "bake", str(fixtures.CORNELL_BOX), "-o", str(out),
                          "--quality", "medium", "--resolution", "64"], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    time.sleep(1.0)
    if p.poll() is not None:
        pytest.skip("the bake finished before the signal")
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    assert out.exists()


def test_ctrl_c_while_the_arguments_are_read_ends_quietly(monkeypatch, capsys):
    from lightbake.cli import main as cli

    def interrupted():
        raise KeyboardInterrupt
    monkeypatch.setattr(cli, "build_parser", interrupted)
    assert cli.main(["bake", str(fixtures.CORNELL_BOX)]) == 130
    assert "interrupted; nothing was written" in capsys.readouterr().err


def test_full_disk_while_writing_is_a_clear_error_with_nothing_left(tmp_path, monkeypatch):
    real = export._write_document

    def full(doc, path):
        tmp = path.with_name(f".{path.name}.partial")
        tmp.write_bytes(b"x")
        tmp.unlink()
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(export, "_write_document", full)
    with pytest.raises(OutputError, match="No space left on device"):
        bake(fixtures.CORNELL_BOX, tmp_path / "o.glb", Settings(quality="draft", resolution=32))
    assert list(tmp_path.iterdir()) == []
    monkeypatch.setattr(export, "_write_document", real)


def test_an_exr_write_the_system_refuses_says_why_with_nothing_left(tmp_path):
    """A real failed write, no mock: the bake runs under a file-size limit (RLIMIT_FSIZE, SIGXFSZ
    ignored, so write() fails with EFBIG as on a full disk) below the EXR's size. OpenImageIO puts
    the reason on the output object and clears it on close; the message was "cannot write X: "."""
    import resource

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (64_000, 64_000))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    r = subprocess.run([sys.executable, "-m", "lightbake", "bake", str(fixtures.HERE / "blender" / "materials.glb"),
                        "-o", str(tmp_path / "o.glb"), "--quality", "draft"], capture_output=True, text=True,
                       preexec_fn=limit, cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 2, r.stderr
    line = r.stderr.strip().splitlines()[-1]
    assert "o_lightmap0.exr" in line and "Traceback" not in r.stderr
    assert line.split("o_lightmap0.exr: ", 1)[1].strip(), line  # a reason follows the path
    assert list(tmp_path.iterdir()) == []


def test_output_folder_that_is_a_file_is_a_clear_error(tmp_path, capsys):
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("")
    assert main(["bake", "-o", str(blocker / "x.glb"), "--quality", "draft", "--resolution", "16"]) == 2
    err = capsys.readouterr().err
    assert "not_a_folder" in err and "Traceback" not in err
