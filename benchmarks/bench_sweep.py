"""Capacity-sweep throughput: UAV-steps/s per controller, policy share of matmul peak, time per cell.

    python benchmarks/bench_sweep.py [--repeats 3] [--airspaces 2048] [--n 10]

In one run, on this machine (the batch sharded over every JAX device, one per core):
1. for each controller, one sweep call of ``--airspaces`` airspaces of scenario 2 with ``--n`` UAVs
   and the middle default density (15 static, 2 dynamic obstacles): UAV-steps per second (UAVs
   still flying, summed over the steps) and slot-steps per second (every UAV slot of every
   airspace, each loop step), compile time apart, median of ``--repeats``;
2. the policy's forward pass alone on the same number of observations: its share of the time of
   one full-slice ``ddpg`` step (timed on the first 100 steps, while every airspace is live), and
   its floating-point rate as a share of
3. the dense matrix-multiply peak measured with a large ``jnp.dot`` (float32);
4. the default sweep's shape (N = 1..20, 3 densities, every controller) at ``--cell-episodes``
   episodes per cell: run time per cell.
Prints markdown that can be pasted into docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

from jaxuam.runtime.hostdevices import set_cpu_devices

set_cpu_devices()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_train import matmul_peak  # noqa: E402

from jaxuam.control import controller_names  # noqa: E402
from jaxuam.runtime.runio import PRETRAINED_DIR, load_policy_dir  # noqa: E402
from jaxuam.sweep import spec as sweep_spec  # noqa: E402
from jaxuam.sweep.batch import build_batch  # noqa: E402
from jaxuam.sweep.run import assemble, build_controllers, make_sweep  # noqa: E402


def _timed_sweep(spec: sweep_spec.SweepSpec, policies: dict, repeats: int,
                 max_steps: int | None = None) -> tuple[float, float, dict]:
    """(compile s, median run s, outcome) of one sweep's programs (``max_steps``: cut short)."""
    batch = build_batch(spec, len(jax.devices()))
    built = build_controllers(spec, policies)
    sweep = make_sweep(spec, [c for c, _ in built], batch.classes, jax.devices(),
                       max_steps=max_steps)
    inputs = sweep.inputs(batch, tuple(w for _, w in built))
    t0 = time.perf_counter()
    compiled, _ = sweep.compile(inputs)
    compile_s = time.perf_counter() - t0
    times, outs = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        outs = compiled(inputs)  # gathered to the host: every slice has ended
        times.append(time.perf_counter() - t0)
    return compile_s, statistics.median(times), assemble(batch, outs)


def main() -> int:
    """Run the benchmark and print the tables."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--airspaces", type=int, default=2048)
    p.add_argument("--n", type=int, default=10)
    p.add_argument("--cell-episodes", type=int, default=20)
    p.add_argument("--matmul-n", type=int, default=4096)
    args = p.parse_args()
    policy = load_policy_dir(PRETRAINED_DIR)
    actor, hidden = policy.params, policy.hidden
    dens = sweep_spec.Density(15, 2, 0)
    print(f"jax {jax.__version__} on {os.cpu_count()} cores, {len(jax.devices())} device(s); "
          f"scenario 2, N = {args.n}, density {dens.label}, {args.airspaces} airspaces; policy "
          f"hidden {hidden}; median of {args.repeats}\n")

    peak = matmul_peak(args.matmul_n, args.repeats)

    print("| controller | compile (s) | run (s) | loop steps | UAV-steps/s (flying) "
          "| ms per loop step |")
    print("|---|---|---|---|---|---|")
    first_step_ms = {}
    for ctrl in controller_names():
        spec = sweep_spec.SweepSpec(ns=(args.n,), densities=(dens,), controllers=(ctrl,),
                                    episodes=args.airspaces)
        compile_s, run_s, out = _timed_sweep(spec, {"ddpg": policy}, args.repeats)
        flying_steps = int(out["flight_steps"].sum())
        loop = int(out["steps"].max())
        # The first 100 steps: every airspace is still live, so the slice runs at full size.
        _, first_s, _ = _timed_sweep(spec, {"ddpg": policy}, args.repeats, max_steps=100)
        first_step_ms[ctrl] = 1000 * first_s / 100
        print(f"| {ctrl} | {compile_s:.1f} | {run_s:.2f} | {loop} | {flying_steps / run_s / 1e6:.2f} M "
              f"| {1000 * run_s / loop:.2f} (full slice: {first_step_ms[ctrl]:.2f}) |")

    # The forward pass alone, on one device's share of a sweep step's observations (every slot
    # of its airspaces): the devices run their shares at once, so this is the step's forward time.
    rows = args.airspaces * args.n // len(jax.devices())
    obs_size = int(policy.meta["obs_size"])
    obs = jax.random.normal(jax.random.PRNGKey(0), (rows, obs_size), jnp.float32)
    apply = jax.jit(policy.net.module().apply)
    jax.block_until_ready(apply(actor, obs))
    cost = apply.lower(actor, obs).compile().cost_analysis()
    flops = float((cost[0] if isinstance(cost, list) else cost)["flops"])
    times = []
    for _ in range(max(args.repeats, 5)):
        t0 = time.perf_counter()
        jax.block_until_ready(apply(actor, obs))
        times.append(time.perf_counter() - t0)
    forward_s = statistics.median(times)
    rate = flops / forward_s
    share = 1000 * forward_s / first_step_ms["ddpg"]
    print(f"\n| measurement | value |\n|---|---|\n"
          f"| matmul peak ({args.matmul_n}^2 float32 `jnp.dot`) | {peak / 1e9:.1f} GFLOP/s |\n"
          f"| policy forward pass, {rows} observations (one device's share) | "
          f"{rate / 1e9:.1f} GFLOP/s = "
          f"{100 * rate / peak:.1f}% of peak, {1000 * forward_s:.2f} ms |\n"
          f"| forward pass share of a full-slice `ddpg` step ({first_step_ms['ddpg']:.2f} ms) | "
          f"{100 * share:.0f}% |")

    lists = [sweep_spec.parse_int_list(v, name, lo=0, keep_order=True) for v, name in (
        (sweep_spec.DEFAULT_STATIC, "static"), (sweep_spec.DEFAULT_DYNAMIC, "dynamic"),
        (sweep_spec.DEFAULT_PPZ, "ppz"))]
    spec = sweep_spec.SweepSpec(ns=sweep_spec.parse_int_list(sweep_spec.DEFAULT_NS, "n", lo=1),
                                densities=sweep_spec.zip_densities(*lists),
                                controllers=controller_names(), episodes=args.cell_episodes)
    compile_s, run_s, _ = _timed_sweep(spec, {"ddpg": policy}, 1)
    n_cells = len(spec.cells())
    print(f"| default sweep shape, {n_cells} cells x {args.cell_episodes} episodes | compile "
          f"{compile_s:.1f} s, run {run_s:.1f} s = {1000 * run_s / n_cells:.0f} ms per cell |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
