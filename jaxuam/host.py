"""What the machine offers a run: the memory available now, the share a run may take, its peak."""

from __future__ import annotations

MEMORY_SHARE = 0.8
"""A run may use at most this share of the memory available when it starts."""


MAX_COMPILE_WORKERS = 4
"""The most programs compiled at once: XLA compiles one program on one thread, so a machine of
K cores compiles K independent programs in about the time of one (each takes its own compiler
memory, ``jaxuam.runtime.sizing.SWEEP_COMPILE_BYTES``)."""


def compile_workers() -> int:
    """Programs to compile at once here (the cores this process may run on, capped)."""
    import os

    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return max(1, min(cores, MAX_COMPILE_WORKERS))


def peak_rss_bytes() -> int:
    """The largest resident memory this process has held so far (bytes; Linux and macOS)."""
    import resource
    import sys

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak if sys.platform == "darwin" else peak * 1024)


def available_memory_bytes() -> int:
    """Physical memory available now (Linux ``MemAvailable``), bytes; a large number elsewhere."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 1 << 62
