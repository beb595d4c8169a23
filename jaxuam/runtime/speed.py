"""How fast this machine runs JAX now, measured in about a second, for the time estimates.

Every time constant of the estimates (``jaxuam.runtime.sizing``: ``PAIR_CHECKS_PER_S``, ``UAV_STEP_S``,
``UPDATE_FLOP_RATE``, the compile times) was measured on the reference machine: the project's
2-core x86_64 machine, quiet. ``slowdown()`` times a short fixed jitted workload of the kinds a
step runs (small matmuls, elementwise maths, a top-k) on one CPU device and divides the median by
``REFERENCE_PROBE_S``, its time there: 2.0 means this machine, as loaded now, runs about half as
fast, and every estimate is scaled by it. It is measured once per process, when a command first
estimates a run, after it has joined any other processes (it starts a JAX backend).
"""

from __future__ import annotations

import functools
import time

import numpy as np

REFERENCE_PROBE_S = 0.089
"""Median seconds of one ``probe`` call on the reference machine (``python -m jaxuam.runtime.speed``)."""

PROBE_ROUNDS = 1024
"""Rounds of the probe's loop: about 0.1 s a call on the reference machine, long enough to
average over the scheduler's time slices when other programs share the cores."""

PROBE_REPEATS = 5
"""Timed ``probe`` calls; their median is the measurement."""

SLOWDOWN_RANGE = (0.25, 20.0)
"""``slowdown()`` is clipped to this range: a reading outside it is a timing accident."""


@functools.cache
def _probe():
    """The jitted probe: ``PROBE_ROUNDS`` rounds of a 64-wide layer, a tanh and a top-8 of 64."""
    import jax
    import jax.numpy as jnp

    def run(x, w):
        def body(_, h):
            h = jnp.tanh(h @ w + 0.1)
            top, _ = jax.lax.top_k(h, 8)
            return h + 1e-3 * jnp.sum(top, axis=-1, keepdims=True)

        return jax.lax.fori_loop(0, PROBE_ROUNDS, body, x)

    return jax.jit(run)


def probe_seconds() -> float:
    """Median wall time of ``PROBE_REPEATS`` probe calls (after one untimed call that compiles)."""
    fn = _probe()
    x = np.full((256, 64), 0.01, np.float32)
    w = (np.random.default_rng(0).standard_normal((64, 64)) / 8).astype(np.float32)
    fn(x, w).block_until_ready()
    times = []
    for _ in range(PROBE_REPEATS):
        t0 = time.perf_counter()
        fn(x, w).block_until_ready()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


@functools.cache
def slowdown() -> float:
    """Seconds this machine, as loaded now, takes for one of the reference's (measured once)."""
    lo, hi = SLOWDOWN_RANGE
    return float(np.clip(probe_seconds() / REFERENCE_PROBE_S, lo, hi))


if __name__ == "__main__":
    print(f"probe {probe_seconds():.4f} s (reference {REFERENCE_PROBE_S} s): slowdown "
          f"{slowdown():.2f}")
