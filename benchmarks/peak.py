"""Peak resident memory of this process from a point on (Linux): `reset()` clears the peak
watermark (ru_maxrss is a lifetime maximum, and the imports' transient can exceed a bake) and
returns the resident size then; `since(base)` is VmHWM minus it. Used by the memory, scaling and
city benchmarks."""


def status(key: str) -> int:
    """A /proc/self/status field in bytes (VmRSS, VmHWM ...)."""
    for line in open("/proc/self/status"):
        if line.startswith(key + ":"):
            return int(line.split()[1]) * 1024
    return 0


def reset() -> int:
    open("/proc/self/clear_refs", "w").write("5")
    return status("VmRSS")


def since(base: int) -> int:
    return status("VmHWM") - base
