"""What the machine offers a run: the memory available now, and the share of it a run may take."""

from __future__ import annotations

MEMORY_SHARE = 0.8
"""A run may use at most this share of the memory available when it starts."""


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
