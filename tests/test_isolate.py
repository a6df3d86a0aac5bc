"""core.isolate: xatlas runs in a forked child; a crash there is survived and the call made again."""

import faulthandler
import os
import signal

import numpy as np
import pytest

from lightbake import fixtures
from lightbake.core import isolate
from lightbake.core.errors import BakeError, InputError
from lightbake.core.settings import Settings
from lightbake.io import load
from lightbake.run.bake import bake
from lightbake.stages import unwrap


def _die(sig):
    faulthandler.disable()  # pytest's dump of the child's stack would only be noise in the log
    os.kill(os.getpid(), sig)


def _crash_once(marker, value):
    if not os.path.exists(marker):
        open(marker, "w").close()
        _die(signal.SIGSEGV)
    return value


def _always(sig):
    _die(sig)


def _refuse():
    raise InputError("load", "x.glb: no mesh")


def test_the_result_comes_back_from_the_child():
    a = np.arange(10.0)
    out = isolate.run("unwrap", "a sum", lambda x: {"twice": 2 * x, "pid": os.getpid()}, a)
    np.testing.assert_array_equal(out["twice"], 2 * a)
    assert out["pid"] != os.getpid()


def test_a_crash_is_survived_and_the_call_made_again(tmp_path):
    notes = []
    assert isolate.run("unwrap", "xatlas", _crash_once, str(tmp_path / "m"), 42, notes=notes) == 42
    assert len(notes) == 1 and "SIGSEGV" in notes[0] and "attempt 1 of 3" in notes[0]


def test_a_call_that_always_crashes_is_a_clear_error():
    notes = []
    with pytest.raises(BakeError, match="unwrap: xatlas crashed 3 times"):
        isolate.run("unwrap", "xatlas", _always, signal.SIGSEGV, notes=notes)
    assert len(notes) == 3


def test_many_calls_run_at_once_and_each_survives_its_crash(tmp_path):
    notes = []
    out = isolate.run_many("unwrap", "charting", _crash_once,
                           [(str(tmp_path / "a"), 1), (str(tmp_path / "b"), 2), (str(tmp_path / "c"), 3)], notes=notes)
    assert out == [1, 2, 3] and len(notes) == 3


def test_a_child_killed_from_outside_is_not_run_again():
    with pytest.raises(BakeError, match="killed"):
        isolate.run("unwrap", "xatlas", _always, signal.SIGKILL)


def test_the_childs_bake_error_is_raised_as_it_was():
    with pytest.raises(InputError) as e:
        isolate.run("unwrap", "xatlas", _refuse)
    assert str(e.value) == "load: x.glb: no mesh"


def test_the_unwrap_in_a_child_is_the_unwrap_in_this_process():
    scene = load.load(fixtures.CORNELL_BOX)
    s = Settings(resolution=128, force_unwrap=True)
    here, there = unwrap._xatlas(scene, s), unwrap.unwrap(scene, s)
    for k in ("uv", "atlas", "chart", "sizes"):
        np.testing.assert_array_equal(getattr(here, k), getattr(there, k))


def test_a_bake_survives_an_xatlas_crash_and_says_so(tmp_path, monkeypatch):
    real = unwrap._xatlas
    marker = str(tmp_path / "crashed")

    def crashing(*args):
        _crash_once(marker, None)
        return real(*args)
    monkeypatch.setattr(unwrap, "_xatlas", crashing)
    s = Settings(quality="draft", resolution=32, force_unwrap=True)
    r = bake(fixtures.CORNELL_BOX, tmp_path / "o.glb", s)
    assert any("xatlas crashed (SIGSEGV, attempt 1 of 3); ran again" in w for w in r.report["warnings"])
    monkeypatch.setattr(unwrap, "_xatlas", real)
    bake(fixtures.CORNELL_BOX, tmp_path / "c.glb", s)
    assert (tmp_path / "o_lightmap0.exr").read_bytes() == (tmp_path / "c_lightmap0.exr").read_bytes()


def _interrupted(value):
    os.kill(os.getpid(), signal.SIGINT)
    return value


def test_a_signal_the_parent_ignores_is_ignored_in_the_child_too():
    # A background bake in a script ignores SIGINT; its xatlas child must not die of the script's Ctrl-C.
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        assert isolate.run("unwrap", "xatlas", _interrupted, 7) == 7
    finally:
        signal.signal(signal.SIGINT, previous)
    with pytest.raises(BakeError, match="killed \\(SIGINT\\)"):  # not ignored: the child dies of it
        isolate.run("unwrap", "xatlas", _interrupted, 7)


def test_the_child_dies_with_its_parent(tmp_path):
    # A bake killed with SIGKILL must not leave xatlas running on in its child.
    import subprocess
    import sys
    import time
    code = ("import os, time, sys\nfrom lightbake.core import isolate\n"
            "def slow():\n    open(%r, 'w').write(str(os.getpid()))\n    time.sleep(30)\n"
            "isolate.run('unwrap', 'xatlas', slow)\n" % str(tmp_path / "child"))
    p = subprocess.Popen([sys.executable, "-c", code])
    for _ in range(200):
        if (tmp_path / "child").exists() and (tmp_path / "child").read_text():
            break
        time.sleep(0.05)
    child = int((tmp_path / "child").read_text())
    p.kill()
    p.wait()
    for _ in range(100):
        if not os.path.exists(f"/proc/{child}") or open(f"/proc/{child}/stat").read().split()[2] == "Z":
            break
        time.sleep(0.05)
    assert not os.path.exists(f"/proc/{child}") or open(f"/proc/{child}/stat").read().split()[2] == "Z"
