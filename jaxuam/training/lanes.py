"""Lanes: several seeds (and reward kinds) trained at once, sharded over the CPU devices."""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P


def lanes_of(seed: int, seeds: int, rewards: list[str]) -> list[dict]:
    """One ``{"seed", "reward"}`` per lane: every seed for each reward kind."""
    return [{"seed": seed + s, "reward": r} for r in rewards for s in range(seeds)]


def lane_mesh(n_lanes: int) -> NamedSharding:
    """Sharding of the lane axis over the largest number of devices that divides it.

    With several processes (``jaxuam.runtime.distributed``) every process must hold lanes: a lane count
    that leaves one idle is refused (``ValueError``).
    """
    devices = jax.devices()
    n_dev = max(d for d in range(1, len(devices) + 1) if n_lanes % d == 0)
    used = {d.process_index for d in devices[:n_dev]}
    if len(used) < jax.process_count():
        raise ValueError(
            f"{n_lanes} lane(s) cannot be shared by {jax.process_count()} processes with "
            f"{len(devices)} devices in all: give --seeds a multiple of {len(devices)}")
    return NamedSharding(Mesh(np.array(devices[:n_dev]), ("lane",)), P("lane"))


def per_lane(fn, sharding: NamedSharding):
    """Run ``fn(x, params)`` for every lane: lanes sharded over devices, one at a time on each.

    Each device loops over its lanes with ``lax.map`` instead of ``vmap``: every lane then runs
    exactly the single-lane program, so the numbers do not depend on how many lanes share a
    device (a vmapped batch of 2 lanes rounds its float32 sums differently from 1 lane).
    """
    spec = sharding.spec

    def local(x, params):
        return jax.lax.map(lambda a: fn(*a), (x, params))

    return jax.shard_map(
        local, mesh=sharding.mesh, in_specs=(spec, spec), out_specs=spec, check_vma=False
    )
