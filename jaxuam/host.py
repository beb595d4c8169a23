"""What the machine offers a run: the memory available now, the share a run may take, its peak."""

from __future__ import annotations

MEMORY_SHARE = 0.8
"""A run may use at most this share of the memory available when it starts."""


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
