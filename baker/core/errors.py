"""The exceptions baker raises.

Every message starts with the stage (``load:``, ``unwrap:`` ...) and names the file, the place in
it and the sizes involved, so that a pipeline log line is enough to act on.
"""

import threading


class BakeError(Exception):
    """Base of every error baker raises on purpose. The CLI maps it to exit status 2."""

    def __init__(self, stage: str, message: str):
        self.stage = stage
        super().__init__(f"{stage}: {message}")


class InputError(BakeError):
    """The input file is malformed, unsupported or unsafe."""


class SettingsError(BakeError):
    """A setting is out of its range or contradicts another."""


class OutputError(BakeError):
    """The output could not be written (read-only folder, full disk ...)."""


class Terminated(BaseException):
    """Raised by the CLI's SIGTERM handler; a BaseException so that no 'except Exception' swallows it."""


_pending = None  # the exception class a signal raised, kept in case the code it landed in swallowed it


def raise_for_signal(exc: type, frame=None) -> None:
    """A signal handler's body: remember the signal, then raise exc (KeyboardInterrupt, Terminated).
    Where the exception is lost (a ctypes callback, as in numba's compiler, prints 'Exception
    ignored' and goes on), the next raise_pending raises it again. Inside an import (frame: the
    handler's; None: raise at once, for a caller with no stage boundary to come) it is only
    remembered: unwinding a half-done import helps no one, and an exception through code that an
    extension runs from a C string (numpy's lazy imports do) makes Python kill itself with the
    signal at exit, whatever status the CLI returns.
    Inside numba's or llvmlite's own Python code (compiling or loading a cached kernel) it is only
    remembered too: an exception there can leave LLVM's objects half made, and their finalizers
    crash the process (SIGSEGV) as it exits; the next ray count (rays.tracer) or stage boundary
    raises it, a moment later."""
    global _pending
    _pending = exc
    while frame is not None:
        name = frame.f_code.co_filename
        if name.startswith("<frozen importlib") or any(part in name for part in _NATIVE_PARTS):
            return
        frame = frame.f_back
    raise exc()


_NATIVE_PARTS = tuple(f"{sep}{package}{sep}" for package in ("numba", "llvmlite") for sep in {"/", "\\"})


def raise_pending_on_main_thread() -> None:
    """raise_pending, where it is safe to raise: on the main thread only (a worker thread's
    exception would be one block's failure, not the bake's)."""
    if _pending is not None and threading.current_thread() is threading.main_thread():
        raise _pending()


def raise_pending() -> None:
    """Raise the exception of a signal noted since clear_pending, if any (StageClock calls this at
    every stage's start and end)."""
    if _pending is not None:
        raise _pending()


def clear_pending() -> None:
    global _pending
    _pending = None
