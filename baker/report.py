"""Stage report: everything timed and counted -> the report JSON (written atomically).

Keys read by outside tools (keep them): lightmaps [{path, width, height}], stages [{name, seconds,
skipped, reason}], solver {method, iterations, history [{seconds, residual, unshot}]}, rays
{form_factors, gather, direct, total}, patches, texels, seconds_total. Paths are relative to the
report's folder.
"""

from __future__ import annotations

import json
import os
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

STAGE_NAMES = ("load", "unwrap", "texels", "patches", "form_factors", "solve", "gather", "lightmap", "export")


class StageClock:
    """Times stages in the order they run; a stage may be entered more than once (its seconds add)."""

    def __init__(self):
        self.t0 = time.perf_counter()
        self.stages = {name: {"name": name, "seconds": 0.0, "skipped": False, "reason": None} for name in STAGE_NAMES}
        self.listeners = []

    @contextmanager
    def stage(self, name: str):
        for f in self.listeners:
            f(name)
        t = time.perf_counter()
        try:
            yield
        finally:
            self.stages[name]["seconds"] += time.perf_counter() - t

    def skip(self, name: str, reason: str) -> None:
        self.stages[name]["skipped"] = True
        self.stages[name]["reason"] = reason

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def table(self) -> list:
        return [dict(self.stages[n]) for n in STAGE_NAMES]


def relative(path: str | os.PathLike, base: str | os.PathLike) -> str:
    return os.path.relpath(Path(path).resolve(), Path(base).resolve()).replace(os.sep, "/")


def _clean(x):
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if np.isfinite(v) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    return x


def write(report: dict, path: str | os.PathLike) -> None:
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        tmp.write_text(json.dumps(_clean(report), indent=1) + "\n")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
