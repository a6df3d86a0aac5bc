"""A native library's call in a forked child process, so that a crash kills the child, not the
bake, and the call is made again.

xatlas charts on worker threads of its own, and its threading has crashed on 2-core machines like
these (jpcy/xatlas pull request 118: crashes "quite consistently" with more threads than cores -
1 on 2-core CI runners); a bake here died by SIGSEGV twice in about 50 runs, inside unwrap, with
no Python thread but the main one. `run` forks (os.fork: the child shares the parent's memory
copy-on-write, so nothing is pickled on the way in, and it works inside daemonic processes such
as a Dask worker's, where multiprocessing may not start children), calls the function in the
child and pickles its result back through a pipe. A child that dies by a crash signal (SEGV,
BUS, ABRT, FPE, ILL) is forked again, up to ATTEMPTS times in all; the result of a call that
succeeds depends on its inputs alone, so a retry gives the same bits. A BakeError in the child
is raised again in the parent; a child killed otherwise (SIGKILL from the OOM killer) is a
BakeError at once. Where there is no fork (Windows), the function runs in this process.
"""

from __future__ import annotations

import logging
import os
import pickle
import signal

from lightbake.core.errors import BakeError

log = logging.getLogger(__name__)
ATTEMPTS = 3
CRASHES = {getattr(signal, n) for n in ("SIGSEGV", "SIGBUS", "SIGABRT", "SIGFPE", "SIGILL") if hasattr(signal, n)}


def run(stage: str, what: str, fn, *args, notes: list | None = None):
    """fn(*args) in a forked child (see the module's docstring). notes: a list that receives one
    line per crash survived, for the bake's warnings."""
    return run_many(stage, what, fn, [args], notes=notes)[0]


def run_many(stage: str, what: str, fn, calls: list, notes: list | None = None) -> list:
    """[fn(*args) for args in calls], each call in a forked child of its own, all at once (the
    callers make as many calls as they want processes), results in order; each call survives
    crashes as `run` does. On an error or an interrupt the children still running are killed."""
    if not hasattr(os, "fork"):
        return [fn(*args) for args in calls]
    live = {}  # call index -> (pid, read fd) of a child not yet reaped
    try:
        for k, args in enumerate(calls):
            live[k] = _start(fn, args)
        return [_outcome(stage, what, fn, args, live, k, notes) for k, args in enumerate(calls)]
    finally:
        for pid, fd in live.values():
            _kill(pid)
            os.close(fd)


def _outcome(stage, what, fn, args, live, k, notes):
    """Call k's result: its child's, or a new child's after a crash (up to ATTEMPTS in all)."""
    for attempt in range(1, ATTEMPTS + 1):
        status, payload = _finish(*live.pop(k))
        if status == "ok":
            return payload
        if status == "bake_error":
            kind, where, message = payload
            raise kind(where, message)
        if status == "error":
            raise BakeError(stage, f"{what} failed ({payload})")
        try:
            name = signal.Signals(payload).name
        except ValueError:
            name = f"signal {payload}"
        if payload not in CRASHES:
            raise BakeError(stage, f"the process running {what} was killed ({name})")
        line = f"{stage}: {what} crashed ({name}, attempt {attempt} of {ATTEMPTS})"
        log.warning(line)
        if notes is not None:
            notes.append(line + ("; ran again" if attempt < ATTEMPTS else ""))
        if attempt < ATTEMPTS:
            live[k] = _start(fn, args)
    raise BakeError(stage, f"{what} crashed {ATTEMPTS} times ({name}); see the log")


def _start(fn, args):
    """Fork a child that calls fn(*args) and writes the pickled outcome to a pipe: (pid, read fd).
    The outcome: ("ok", result) | ("bake_error", (class, stage, message)) | ("error", text)."""
    read_end, write_end = os.pipe()
    parent = os.getpid()
    pid = os.fork()
    if pid == 0:  # the child: never returns into the parent's code
        code = 1
        try:
            _die_with(parent)
            os.close(read_end)
            for sig in (signal.SIGINT, signal.SIGTERM):  # the parent handles these, and kills the child
                if signal.getsignal(sig) != signal.SIG_IGN:  # ignored by the parent: by the child too
                    signal.signal(sig, signal.SIG_DFL)
            try:
                out = ("ok", fn(*args))
            except BakeError as e:
                message = str(e).split(": ", 1)[1] if str(e).startswith(f"{e.stage}: ") else str(e)
                out = ("bake_error", (type(e), e.stage, message))
            except Exception as e:  # noqa: BLE001 - reported to the parent as text
                out = ("error", f"{type(e).__name__}: {e}")
            data = pickle.dumps(out, protocol=pickle.HIGHEST_PROTOCOL)
            with os.fdopen(write_end, "wb") as f:
                f.write(data)
            code = 0
        finally:
            os._exit(code)
    os.close(write_end)
    return pid, read_end


def _die_with(parent: int) -> None:
    """In a child: be killed when the parent dies (Linux's PR_SET_PDEATHSIG), so that a bake killed
    with SIGKILL leaves no xatlas running on; elsewhere, or if the parent is gone already, exit."""
    try:
        import ctypes
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:
        os._exit(1)


def _finish(pid, read_end):
    """The outcome of a child from _start (closing its pipe, reaping it), or ("signal", number)
    if it died by one. A child still running when this is interrupted (Ctrl-C, SIGTERM) is
    killed."""
    try:
        with os.fdopen(read_end, "rb") as f:
            data = f.read()
        _, status = os.waitpid(pid, 0)
        pid = 0
    finally:
        if pid:
            _kill(pid)
    if os.WIFSIGNALED(status):
        return "signal", os.WTERMSIG(status)
    if os.WEXITSTATUS(status) != 0 or not data:
        return "error", f"its process exited with status {os.WEXITSTATUS(status)}"
    return pickle.loads(data)


def _kill(pid):
    try:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
    except OSError:  # gone already, or reaped
        pass
