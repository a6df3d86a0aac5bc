"""Whether numba's on-disk cache holds lightbake's compiled kernels for this source and Python:
the first run after an install (or an upgrade) compiles them, about 10 s on a 2-core machine,
and the command line says so before it starts rather than seeming to hang."""

from __future__ import annotations

# Measured here (2 cores): the default Cornell box bake took 16.9 s with numba's cache empty
# (NUMBA_CACHE_DIR an empty folder) and 6.2 s next time.
COMPILE_SECONDS = 10


def kernels_cached() -> bool | None:
    """True when each kernel module of lightbake.rays has cache entries numba will load for its
    present source, False when one has none (a fresh install or upgrade: its kernels will be
    compiled), None when it cannot tell (numba's cache layout is not public: a numba that changes
    it gets no message, never a failure). Helpers inlined into other kernels, or only called
    from them, are never cached themselves, so a module counts as cached by any entry."""
    try:
        from numba.core.registry import CPUDispatcher

        from lightbake.rays import kernels, raster_kernels, rtcore
        # estimates and sums are left out: a bake without gather rays or --directional calls none of
        # theirs, so their caches would stay empty and every such run would say it compiles
        for module in (kernels, raster_kernels, rtcore):
            dispatchers = [f for f in vars(module).values() if isinstance(f, CPUDispatcher)
                           and f.__module__ == module.__name__]
            # _load_index is {} when the index is missing or stale (the source changed)
            if dispatchers and not any(f._cache._cache_file._load_index() for f in dispatchers):
                return False
        return True
    except Exception:
        return None
