"""Cost of a step against N at a fixed density: per step, per UAV-step, and peak memory.

    python benchmarks/bench_scaling.py [--ns 50,100,250,500,1000,2000,4000] [--controllers straight,mvp]

The airspace grows with N so that the density stays at ``--per-100km2`` UAVs per 100 km² (50:
where today's controllers reach their 0.95 capacity, 45-64), with 30 static and 4 dynamic
obstacles per 100 km² placed uniformly (the default sweep's densest). For each N and controller,
in a fresh subprocess (so that its peak memory is its own): ``--airspaces`` airspaces flown for
``--steps`` steps from reset (every UAV still flying: the full per-step load), one jitted call;
compile time apart, the median of ``--repeats`` runs, and the process's peak RSS. The per-UAV-step
cost of an O(N) step stays flat as N grows; with dense pairs it grows in proportion to N.
Prints a markdown table that can be pasted into the README.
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


def measure(n: int, controller: str, airspaces: int, steps: int, repeats: int,
            per_100km2: float) -> dict:
    """One (N, controller) measurement in this process."""
    import jax

    from jaxuam.airspace.stages import make_stage
    from jaxuam.control import make_controller
    from jaxuam.evaluation.rollout import make_rollout

    side_m = 1000.0 * math.sqrt(100.0 * n / per_100km2)
    area_km2 = (side_m / 1000.0) ** 2
    n_static, n_dynamic = round(0.30 * area_km2), round(0.04 * area_km2)
    limits, params = make_stage(
        "swarm", limits_overrides={"max_uavs": n, "max_static": n_static, "max_dynamic": n_dynamic,
                                   "area_m": side_m},
        scenario_overrides={"n_uavs": n, "n_static": n_static, "n_dynamic": n_dynamic,
                            "uniform_placement": 1})
    ctrl, weights = make_controller(controller)
    rollout = make_rollout(limits, ctrl, max_steps=steps)
    keys = jax.random.split(jax.random.PRNGKey(0), airspaces)
    t0 = time.perf_counter()
    compiled = jax.jit(rollout).lower(keys, params, weights).compile()
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(keys, params, weights))
        times.append(time.perf_counter() - t0)
    run_s = statistics.median(times)
    return {"n": n, "controller": controller, "side_km": side_m / 1000, "static": n_static,
            "dynamic": n_dynamic, "compile_s": compile_s, "run_s": run_s,
            "step_ms": 1000 * run_s / steps,
            "uav_step_us": 1e6 * run_s / (steps * n * airspaces),
            "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20}


def main() -> None:
    """Measure every (N, controller) in a subprocess each; print the table."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--ns", default="50,100,250,500,1000,2000,4000")
    p.add_argument("--controllers", default="straight,mvp")
    p.add_argument("--airspaces", type=int, default=2)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--per-100km2", type=float, default=50.0)
    p.add_argument("--one", default=None, help=argparse.SUPPRESS)  # "N,controller": the child
    args = p.parse_args()
    if args.one:
        n, controller = args.one.split(",")
        print(json.dumps(measure(int(n), controller, args.airspaces, args.steps, args.repeats,
                                 args.per_100km2)))
        return
    rows = []
    for controller in args.controllers.split(","):
        for n in (int(v) for v in args.ns.split(",")):
            child = subprocess.run(
                [sys.executable, __file__, "--one", f"{n},{controller}", "--airspaces",
                 str(args.airspaces), "--steps", str(args.steps), "--repeats", str(args.repeats),
                 "--per-100km2", str(args.per_100km2)], capture_output=True, text=True)
            if child.returncode != 0:
                print(f"N = {n} {controller}: failed ({child.stderr.strip().splitlines()[-1:]})",
                      flush=True)
                continue
            rows.append(json.loads(child.stdout.strip().splitlines()[-1]))
            r = rows[-1]
            print(f"N = {n} {controller}: {r['step_ms']:.1f} ms/step, {r['uav_step_us']:.2f} "
                  f"us/UAV-step, peak {r['peak_rss_gb']:.2f} GB", flush=True)
    print(f"\n{args.airspaces} airspaces, {args.steps} steps from reset, median of "
          f"{args.repeats}; {args.per_100km2:g} UAVs, 30 static and 4 dynamic obstacles per "
          "100 km²\n")
    print("| controller | N | side (km) | obstacles | compile (s) | ms per step | us per UAV-step "
          "| x vs smallest N | peak RSS (GB) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        base = next(b for b in rows if b["controller"] == r["controller"])
        print(f"| {r['controller']} | {r['n']} | {r['side_km']:.1f} | {r['static']} + "
              f"{r['dynamic']} | {r['compile_s']:.1f} | {r['step_ms']:.1f} | "
              f"{r['uav_step_us']:.2f} | {r['uav_step_us'] / base['uav_step_us']:.2f} | "
              f"{r['peak_rss_gb']:.2f} |")


if __name__ == "__main__":
    main()
