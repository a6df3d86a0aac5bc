"""Where each ray stage's CPU time goes (issue 7, item 1): bakes sampled by py-spy, every sample of
every thread put in one stage and one kind of code.

    python benchmarks/ray_profile.py [SCENE] [--resolution 256] [--bakes 10] [--rate 20]

Needs py-spy (`pip install py-spy`; it reads the process's memory, so it may need ptrace rights).
The bakes run in a child process, which py-spy joins (`record --native --idle --format
chrometrace --pid`) after a warm-up bake (loading numba's kernels is not a stage's work).

py-spy's trace gives, per thread, the stack seen between two samples. A stack belongs to the ray
stage of its first frame in a stage module (texels.py, formfactors.py, gather.py), found below
`bake` on the main thread or below a block's entry on a pool thread; a pool thread's stack that
shows no stage (a cast handed to the tracer's threads) takes the stage the main thread is in at
that moment. Stacks of the other stages are left out. Its kind is read from the stack:
- embree: a frame in libembree (the traversal);
- compiled: the leaf is numba's compiled code (a frame with no symbol) and no Embree frame;
- numpy: the leaf is in numpy's or scipy's own libraries (array arithmetic, indexing, random numbers);
- python: the leaf is a Python frame or the interpreter's C code (libpython), or numba's dispatcher
  (the cost of calling a compiled function from Python): the Python overhead the issue counts;
- other: C libraries (libc's memcpy and malloc, OpenBLAS, ...);
- waiting (counted apart): blocked in a lock, a condition or a queue.
Shares are of each stage's busy thread time. At 20 samples a second the sampled busy time matches
the threads times the stage's wall time; at a few hundred, py-spy's own cost skews the split.
"""

from __future__ import annotations

import argparse
import bisect
import collections
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

STAGE_OF_MODULE = {"texels.py": "texels", "formfactors.py": "form_factors", "gather.py": "gather"}
KINDS = ("embree", "compiled", "numpy", "python", "other")  # "waiting" is counted apart
WAITS = ("/threading.py", "/queue.py", "/concurrent/futures/_base.py", "/concurrent/futures/thread.py",
         "/numba/core/compiler_lock.py")


def _python(frame) -> bool:
    return frame[1].endswith(".py") or frame[1].startswith("<frozen")


def own_stage(stack) -> str | None:
    """The stage a stack shows by itself: its first frame in a baker module other than the driver
    and the tracer (bake.py, raycast.py, rtcore.py, kernels.py); '' for another stage (patches,
    solve, ...), None when the stack shows none (a pool thread casting for whichever stage)."""
    for name, file in stack:
        if "/baker/" in file:
            module = file.rsplit("/", 1)[-1]
            if module not in ("bake.py", "raycast.py", "rtcore.py", "kernels.py"):
                return STAGE_OF_MODULE.get(module, "")
    return None


def kind_of(stack) -> str:
    leaf = stack[-1]
    if any("libembree" in f for _, f in stack):
        return "embree"
    if leaf[1] == "?":
        return "compiled"  # numba's code has no symbols
    python = [f for f in stack if _python(f)]
    if not _python(leaf) and leaf[1].endswith(".so.6") and python and python[-1][1].endswith(WAITS):
        return "waiting"  # blocked in a lock, a condition or a queue (libc under threading's wait)
    if _python(leaf):
        return "python"
    lib = leaf[1]
    if "_dispatcher" in lib or "libpython" in lib or lib.endswith((".c", ".h")):
        return "python"  # the interpreter's C code, or numba's dispatcher (calling a compiled function)
    if "/numpy/" in lib or "/scipy/" in lib:
        return "numpy"
    return "other"


def intervals(trace: list):
    """py-spy's chrometrace (begin and end events of frames, per thread, at the sampling times) as
    (thread, start, end, stack) runs: the stack each thread was seen with between two samples."""
    by_thread: dict = collections.defaultdict(list)
    for e in trace:
        by_thread[e["tid"]].append(e)
    for tid, events in by_thread.items():
        stack, t_prev = [], None
        for e in events:  # in the order written: by time, ends before begins at one time
            if t_prev is not None and e["ts"] != t_prev and stack:
                yield tid, t_prev, e["ts"], tuple(stack)
            t_prev = e["ts"]
            if e["ph"] == "B":
                stack.append((e["name"], e["args"]["filename"]))
            elif stack:
                stack.pop()


def classify(trace: list) -> dict:
    """Thread-microseconds by stage and kind. A pool thread's stack that shows no stage (a cast
    from Tracer's chunks) takes the stage the main thread (the one running bake) is in then."""
    runs = list(intervals(trace))
    main = next((tid for tid, _, _, st in runs if any(n == "bake" and f.endswith("/baker/bake.py") for n, f in st)), None)
    timeline = sorted((t0, t1, own_stage(st)) for tid, t0, t1, st in runs if tid == main)
    starts = [t0 for t0, _, _ in timeline]
    out: dict = collections.defaultdict(collections.Counter)
    for tid, t0, t1, st in runs:
        stage = own_stage(st)
        if stage is None and tid != main:
            i = bisect.bisect_right(starts, (t0 + t1) / 2) - 1
            stage = timeline[i][2] if i >= 0 and timeline[i][1] >= (t0 + t1) / 2 else None
        if stage:
            out[stage][kind_of(st)] += t1 - t0
    return out


def child(a) -> int:
    """A warm-up bake (loading numba's compiled kernels is not the stage's work), then 'ready' on
    stdout; the sampled bakes start once the parent writes a line back (py-spy attached)."""
    from lightbake.core.settings import Settings
    from lightbake.run.bake import bake
    with tempfile.TemporaryDirectory() as d:
        def one(k):
            return bake(Path(a.scene), Path(d) / f"o{k}.glb", Settings(quality=a.quality, resolution=a.resolution, seed=k)).report
        one(0)
        print("ready", flush=True)
        sys.stdin.readline()
        reports = [one(k + 1) for k in range(a.bakes)]
    seconds = {x["name"]: statistics.median(r["stages"][i]["seconds"] for r in reports)
               for i, x in enumerate(reports[0]["stages"])}
    print(json.dumps({"seconds": seconds, "threads": reports[0]["settings"]["threads"]}), flush=True)
    return 0


def main(argv=None) -> int:
    from lightbake import fixtures
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", nargs="?", default=str(fixtures.CORNELL_BOX))
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--quality", default="medium")
    ap.add_argument("--bakes", type=int, default=10)
    ap.add_argument("--rate", type=int, default=20, help="samples a second a thread")
    ap.add_argument("--keep", help="copy py-spy's raw samples to this file")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        return child(a)
    spy = shutil.which("py-spy")
    if spy is None:
        print("py-spy is not installed: pip install py-spy", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as d:
        raw = Path(d) / "trace.json"
        baker = subprocess.Popen([sys.executable, __file__, a.scene, "--resolution", str(a.resolution), "--quality",
                                  a.quality, "--bakes", str(a.bakes), "--child"], stdin=subprocess.PIPE,
                                 stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
        if baker.stdout.readline().strip() != "ready":
            return 1
        spy_run = subprocess.Popen([spy, "record", "--native", "--idle", "--format", "chrometrace", "-r", str(a.rate),
                                    "-o", str(raw), "--pid", str(baker.pid)],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(1.0)  # py-spy attached
        baker.stdin.write("go\n")
        baker.stdin.flush()
        measured = json.loads(baker.stdout.readline())
        baker.wait()
        err = spy_run.communicate()[1]
        if baker.returncode != 0 or not raw.exists():
            print(err.strip()[-2000:], file=sys.stderr)
            return 1
        counts = classify(json.loads(raw.read_text()))
        if a.keep:
            shutil.copy(raw, a.keep)
    print(f"scene {a.scene}: {a.bakes} bakes at {a.quality}, {a.resolution} after a warm-up bake; py-spy --native "
          f"--idle at {a.rate} Hz; shares of each stage's busy thread time")
    print(f"{'stage':<14}" + "".join(f"{k:>10}" for k in KINDS) + f"{'busy s':>8}{'wait s':>8}{'wall s':>8}")
    for stage in ("texels", "form_factors", "gather"):
        c = counts.get(stage, collections.Counter())
        busy = sum(v for k, v in c.items() if k != "waiting")
        if not busy:
            continue
        print(f"{stage:<14}" + "".join(f"{c[k] / busy:>10.1%}" for k in KINDS)
              + f"{busy / 1e6 / a.bakes:>8.2f}{c['waiting'] / 1e6 / a.bakes:>8.2f}{measured['seconds'][stage]:>8.3f}")
    print(f"busy s, wait s: thread-seconds a bake, busy and blocked (all threads); wall s: the stage's median seconds "
          f"in the reports, {measured['threads']} threads (busy s near threads x wall s: the threads were kept busy)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
