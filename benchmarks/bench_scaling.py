"""Cost of a step against N at a fixed density: per step, per UAV-step, and peak memory.

    python benchmarks/bench_scaling.py [--ns 50,250,...,4000] [--controllers straight,mvp]
        [--pairs dense,grid]

The airspace grows with N so that the density stays at ``--per-100km2`` UAVs per 100 km² (50:
where today's controllers reach their 0.95 capacity, 45-64), with 30 static and 4 dynamic
obstacles per 100 km² placed uniformly (the default sweep's densest). For each N and controller,
in a fresh subprocess (so that its peak memory is its own): ``--airspaces`` airspaces reset once,
then flown for ``--steps`` steps (every UAV still flying: the full per-step load) in one jitted
call, timed without the reset; compile time apart, the median of ``--repeats`` runs, and the
process's peak RSS. The per-UAV-step
cost of an O(N) step stays flat as N grows; with dense pairs it grows in proportion to N. Both
pair paths are measured in one run (``--pairs``): dense, and the neighbour grids that
``jaxuam.evaluation.neighbourhood.grids_for`` sizes (forced on at every N, to show the crossover).
Prints a markdown table that can be pasted into docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import statistics
import subprocess
import sys
import time


def measure(n: int, controller: str, pairs: str, airspaces: int, steps: int, repeats: int,
            per_100km2: float) -> dict:
    """One (N, controller, pair path) measurement in this process."""
    import dataclasses

    import jax

    from jaxuam.airspace.stages import make_stage
    from jaxuam.control import make_controller
    from jaxuam.evaluation.neighbourhood import grids_for
    from jaxuam.evaluation.rollout import fly, reset_airspaces

    side_m = 1000.0 * math.sqrt(100.0 * n / per_100km2)
    area_km2 = (side_m / 1000.0) ** 2
    n_static, n_dynamic = round(0.30 * area_km2), round(0.04 * area_km2)
    limits, params = make_stage(
        "swarm", limits_overrides={"max_uavs": n, "max_static": n_static, "max_dynamic": n_dynamic,
                                   "area_m": side_m},
        scenario_overrides={"n_uavs": n, "n_static": n_static, "n_dynamic": n_dynamic,
                            "uniform_placement": 1})
    grids = grids_for(limits, params) if pairs == "grid" else None
    limits = dataclasses.replace(limits, neighbours=grids)
    ctrl, weights = make_controller(controller)
    keys = jax.random.split(jax.random.PRNGKey(0), airspaces)
    start = jax.block_until_ready(jax.jit(lambda k: reset_airspaces(limits, k, params))(keys))
    flight = jax.jit(lambda s, w: fly(limits, ctrl, w, None, params, start=s, max_steps=steps))
    t0 = time.perf_counter()
    compiled = flight.lower(start, weights).compile()
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(start, weights))
        times.append(time.perf_counter() - t0)
    run_s = statistics.median(times)
    return {"n": n, "controller": controller, "pairs": pairs,
            "candidates": "-" if grids is None else f"{3 * grids.near_slots} / {3 * grids.far_slots}",
            "side_km": side_m / 1000, "static": n_static,
            "dynamic": n_dynamic, "compile_s": compile_s, "run_s": run_s,
            "step_ms": 1000 * run_s / steps,
            "uav_step_us": 1e6 * run_s / (steps * n * airspaces),
            "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20}


def _child(n: int, controller: str, pairs: str, args: argparse.Namespace) -> dict | None:
    """Measure one (N, controller, pair path) in a fresh process; ``None`` if it failed."""
    child = subprocess.run(
        [sys.executable, __file__, "--one", f"{n},{controller},{pairs}", "--airspaces",
         str(args.airspaces), "--steps", str(args.steps), "--repeats", str(args.repeats),
         "--per-100km2", str(args.per_100km2)], capture_output=True, text=True)
    if child.returncode != 0:
        print(f"N = {n} {controller} {pairs}: failed "
              f"({child.stderr.strip().splitlines()[-1:]})", flush=True)
        return None
    r = json.loads(child.stdout.strip().splitlines()[-1])
    print(f"N = {n} {controller} {pairs}: {r['step_ms']:.1f} ms/step, {r['uav_step_us']:.2f} "
          f"us/UAV-step, peak {r['peak_rss_gb']:.2f} GB", flush=True)
    return r


def _table(rows: list[dict]) -> None:
    """The markdown table: per (controller, pairs), each N against that path's smallest N."""
    print("| controller | pairs | N | side (km) | obstacles | candidates near / far | compile (s) "
          "| ms per step | us per UAV-step | x vs smallest N | peak RSS (GB) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        base = next(b for b in rows
                    if b["controller"] == r["controller"] and b["pairs"] == r["pairs"])
        print(f"| {r['controller']} | {r['pairs']} | {r['n']} | {r['side_km']:.1f} | "
              f"{r['static']} + {r['dynamic']} | {r['candidates']} | {r['compile_s']:.1f} | "
              f"{r['step_ms']:.1f} | {r['uav_step_us']:.2f} | "
              f"{r['uav_step_us'] / base['uav_step_us']:.2f} | {r['peak_rss_gb']:.2f} |")


def main() -> None:
    """Measure every (N, controller, pair path) in a subprocess each; print the table."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--ns", default="50,250,500,1000,1500,2000,4000")
    p.add_argument("--controllers", default="straight,mvp")
    p.add_argument("--pairs", default="dense,grid",
                   help="pair paths: dense (every UAV against every entity) and/or grid "
                        "(neighbour grids, jaxuam.evaluation.neighbourhood.grids_for)")
    p.add_argument("--airspaces", type=int, default=2)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--per-100km2", type=float, default=50.0)
    p.add_argument("--one", default=None, help=argparse.SUPPRESS)  # "N,controller,pairs": child
    args = p.parse_args()
    if args.one:
        n, controller, pairs = args.one.split(",")
        print(json.dumps(measure(int(n), controller, pairs, args.airspaces, args.steps,
                                 args.repeats, args.per_100km2)))
        return
    rows = [r for controller in args.controllers.split(",") for pairs in args.pairs.split(",")
            for n in (int(v) for v in args.ns.split(","))
            if (r := _child(n, controller, pairs, args)) is not None]
    print(f"\n{args.airspaces} airspaces, {args.steps} steps from reset, median of "
          f"{args.repeats}; {args.per_100km2:g} UAVs, 30 static and 4 dynamic obstacles per "
          "100 km²\n")
    _table(rows)


if __name__ == "__main__":
    main()
