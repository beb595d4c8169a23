"""One JAX CPU device per core, so that batch axes shard over the cores."""

from __future__ import annotations

import os


def set_cpu_devices() -> None:
    """Ask XLA for one host device per core unless ``XLA_FLAGS`` already sets a count.

    Call before JAX first uses a device (the CLIs call it before anything runs).
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={os.cpu_count() or 1}"
