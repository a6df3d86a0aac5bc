"""Start-up (issue 26, part 3): how long each command takes before it does its work, and what it
imports to get there. Every figure is the median wall time of --repeat fresh processes.

    python benchmarks/startup.py [--repeat 5]

Rows: `lightbake --help` and each command's --help (parsing only: they must load nothing of the
baker); `lightbake bake` of a missing file (the error path: arguments read, the file refused);
the imports a bake pays before its first stage (`import lightbake.run.bake`) and numba's first
compiled call in a process (loading the cached kernels: rays.rtcore's check) and the lightmap
stage's first noise band (its quantile's imports: scipy.stats took a second), from
`python -X importtime` and a timer in the process; `lightbake info` of the Cornell box (load and
the geometry stages run) and `lightbake view --screenshot` of a draft bake of it (320x240).
"""

from __future__ import annotations

import argparse
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "lightbake"]
HEAVY = ("numba", "embreex", "scipy", "OpenImageIO", "pyoidn", "xatlas", "moderngl", "pygltflib")


def wall(cmd: list, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def import_time(module: str, repeat: int) -> tuple[float, list]:
    """Median seconds `python -X importtime` gives module (cumulative), and the heavy packages it loads."""
    times, heavy = [], []
    for _ in range(repeat):
        r = subprocess.run([sys.executable, "-X", "importtime", "-c", f"import {module}"], capture_output=True, text=True)
        rows = [re.match(r"import time:\s+(\d+) \|\s+(\d+) \|( *)(\S+)", x) for x in r.stderr.splitlines()]
        rows = [m for m in rows if m]
        times.append(next(int(m[2]) for m in rows if m[4] == module) / 1e6)
        heavy = sorted({m[4].split(".")[0] for m in rows} & set(HEAVY))
    return statistics.median(times), heavy


def in_process(code: str, repeat: int) -> float:
    """Median of the seconds a snippet prints (its own timer, in a fresh process)."""
    out = [float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()[-1])
           for _ in range(repeat)]
    return statistics.median(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args(argv)
    n = a.repeat
    rows = []
    for args in (["--help"], ["bake", "--help"], ["info", "--help"], ["view", "--help"]):
        rows.append((f"lightbake {' '.join(args)}", wall(CLI + args, n)))
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        rows.append(("lightbake bake missing.glb (refused)", wall(CLI + ["bake", str(d / "missing.glb"), "-o", str(d / "o.glb")], n)))
        seconds, heavy = import_time("lightbake.cli.main", n)
        rows.append((f"import lightbake.cli.main (importtime; heavy: {', '.join(heavy) or 'none'})", seconds))
        seconds, heavy = import_time("lightbake.run.bake", n)
        rows.append(("import lightbake.run.bake (importtime)", seconds))
        rows.append(("numba's first compiled call (rtcore check)", in_process(
            "import time\nfrom lightbake.rays import rtcore\nt = time.perf_counter()\nrtcore.available()\n"
            "print(time.perf_counter() - t)", n)))
        rows.append(("a bake's first noise band (its imports beyond run.bake's)", in_process(
            "import time\nimport lightbake.run.bake\nfrom lightbake.stages import lightmap\nt = time.perf_counter()\n"
            "lightmap.noise_band(16)\nprint(time.perf_counter() - t)", n)))
        rows.append(("lightbake info (Cornell box)", wall(CLI + ["info"], n)))
        subprocess.run(CLI + ["bake", "-o", str(d / "lit.glb"), "--quality", "draft", "--resolution", "64"],
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        rows.append(("lightbake view --screenshot (320x240)", wall(
            CLI + ["view", str(d / "lit.glb"), "--screenshot", str(d / "shot.png"), "--size", "320x240"], n)))
    for name, seconds in rows:
        print(f"{name:<72} {seconds:6.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
