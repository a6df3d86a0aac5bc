"""Progress within a stage: the stage's loops tell how much of a pass is done (rays cast of the
pass's total, denoising regions, the solver's way to its tolerance), and whoever listens (the
bake's StageClock, then the command line's progress line) hears it. A context variable holds the
listener, so worker threads and other bakes running in other threads tell nobody."""

from __future__ import annotations

import contextvars
from contextlib import contextmanager

_listener = contextvars.ContextVar("lightbake_progress", default=None)


def listening() -> bool:
    return _listener.get() is not None


def tell(done: float, total: float, unit: str | None = None) -> None:
    """done of total in the running pass; (0, total) starts a pass. unit: what is counted
    ('rays'), or None for a fraction."""
    f = _listener.get()
    if f is not None:
        f(float(done), float(total), unit)


@contextmanager
def listen(f):
    """Within the block, tell(...) calls f(done, total, unit)."""
    token = _listener.set(f)
    try:
        yield
    finally:
        _listener.reset(token)
