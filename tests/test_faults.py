"""Faults: interrupted bakes and unwritable outputs leave nothing behind (issue 6, item 4)."""

import errno
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import fixtures
from baker import export
from baker.bake import bake
from baker.errors import OutputError
from baker.settings import Settings
from cli.main import main

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
@pytest.mark.parametrize("after", [1.0, 2.5])
def test_signal_in_the_middle_leaves_no_output_and_no_temporary_file(tmp_path, sig, code, after):
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    p = subprocess.Popen([sys.executable, "-m", "cli.main", "bake", str(fixtures.CORNELL_BOX), "-o", str(out / "c.glb"),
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


def test_output_folder_that_is_a_file_is_a_clear_error(tmp_path, capsys):
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("")
    assert main(["bake", "-o", str(blocker / "x.glb"), "--quality", "draft", "--resolution", "16"]) == 2
    err = capsys.readouterr().err
    assert "not_a_folder" in err and "Traceback" not in err
