"""Capacity-sweep throughput: UAV-steps/s per controller, policy share of matmul peak, time per cell.

    python benchmarks/bench_sweep.py [--repeats 3] [--airspaces 2048] [--n 10]

In one run, on this machine (the batch sharded over every JAX device, one per core):
1. for each controller, one sweep call of ``--airspaces`` airspaces of scenario 2 with ``--n`` UAVs
   and the middle default density (9 static, 1 dynamic obstacle): UAV-steps per second (UAVs
   still flying, summed over the steps) and slot-steps per second (every UAV slot of every
   airspace, each loop step), compile time apart, median of ``--repeats``;
2. the policy's forward pass alone on the same number of observations, its floating-point rate
   as a share of
3. the dense matrix-multiply peak measured with a large ``jnp.dot`` (float32);
4. the default sweep's shape (N = 1..20, 3 densities, 4 controllers) at ``--cell-episodes``
   episodes per cell: run time per cell.
Prints markdown that can be pasted into the README.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={os.cpu_count() or 1}")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_train import matmul_peak  # noqa: E402

from jaxuam import capacity  # noqa: E402
from jaxuam.agents.networks import Actor  # noqa: E402
from jaxuam.capacity_cli import PRETRAINED_DIR  # noqa: E402
from jaxuam.runio import load_actor  # noqa: E402


def _timed_sweep(spec: capacity.SweepSpec, actor, hidden, repeats: int) -> tuple[float, float, dict]:
    """(compile s, median run s, outcome) of one sweep call."""
    batch = capacity.build_batch(spec, len(jax.devices()))
    fn, sharding = capacity.make_sweep(spec, hidden, batch.local_sizes, jax.devices())
    keys = jax.device_put(batch.keys, sharding)
    counts = jax.device_put(batch.counts, sharding)
    t0 = time.perf_counter()
    compiled = fn.lower(keys, counts, actor).compile()
    compile_s = time.perf_counter() - t0
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(keys, counts, actor))
        times.append(time.perf_counter() - t0)
    return compile_s, statistics.median(times), {k: jax.device_get(v) for k, v in out.items()}


def main() -> int:
    """Run the benchmark and print the tables."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--airspaces", type=int, default=2048)
    p.add_argument("--n", type=int, default=10)
    p.add_argument("--cell-episodes", type=int, default=20)
    p.add_argument("--matmul-n", type=int, default=4096)
    args = p.parse_args()
    actor, hidden, _ = load_actor(PRETRAINED_DIR)
    dens = capacity.Density(9, 1, 0)
    print(f"jax {jax.__version__} on {os.cpu_count()} cores, {len(jax.devices())} device(s); "
          f"scenario 2, N = {args.n}, density {dens.label}, {args.airspaces} airspaces; policy "
          f"hidden {hidden}; median of {args.repeats}\n")

    peak = matmul_peak(args.matmul_n, args.repeats)

    print("| controller | compile (s) | run (s) | loop steps | UAV-steps/s (flying) | slot-steps/s |")
    print("|---|---|---|---|---|---|")
    for ctrl in capacity.CONTROLLERS:
        spec = capacity.SweepSpec(ns=(args.n,), densities=(dens,), controllers=(ctrl,),
                               episodes=args.airspaces)
        compile_s, run_s, out = _timed_sweep(spec, actor, hidden, args.repeats)
        flying_steps = int(out["flight_steps"].sum())
        loop = int(out["steps"].max())
        slots = loop * out["status"].shape[0] * out["status"].shape[1]
        print(f"| {ctrl} | {compile_s:.1f} | {run_s:.2f} | {loop} | {flying_steps / run_s / 1e6:.2f} M "
              f"| {slots / run_s / 1e6:.2f} M |")

    # The forward pass alone, on one sweep step's observations (every slot of every airspace).
    rows = args.airspaces * args.n
    obs = jax.random.normal(jax.random.PRNGKey(0), (rows, 8), jnp.float32)
    apply = jax.jit(Actor(hidden=hidden).apply)
    jax.block_until_ready(apply(actor, obs))
    widths = (8, *hidden, 2)
    flops = 2.0 * rows * sum(a * b for a, b in zip(widths[:-1], widths[1:], strict=True))
    times = []
    for _ in range(max(args.repeats, 5)):
        t0 = time.perf_counter()
        jax.block_until_ready(apply(actor, obs))
        times.append(time.perf_counter() - t0)
    rate = flops / statistics.median(times)
    print(f"\n| measurement | value |\n|---|---|\n"
          f"| matmul peak ({args.matmul_n}^2 float32 `jnp.dot`) | {peak / 1e9:.1f} GFLOP/s |\n"
          f"| policy forward pass, {rows} observations | {rate / 1e9:.1f} GFLOP/s = "
          f"{100 * rate / peak:.1f}% of peak |")

    spec = capacity.SweepSpec(ns=tuple(range(1, 21)),
                           densities=capacity.zip_densities((0, 9, 18), (0, 1, 2), (0,)),
                           controllers=capacity.CONTROLLERS, episodes=args.cell_episodes)
    compile_s, run_s, _ = _timed_sweep(spec, actor, hidden, 1)
    n_cells = len(spec.cells())
    print(f"| default sweep shape, {n_cells} cells x {args.cell_episodes} episodes | compile "
          f"{compile_s:.1f} s, run {run_s:.1f} s = {1000 * run_s / n_cells:.0f} ms per cell |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
