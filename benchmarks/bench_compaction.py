"""What the UAV stages save: one UAV class of a sweep flown with and without them, per controller.

    python benchmarks/bench_compaction.py [--n 1..64] [--uav-class 64] [--episodes 2]
        [--controllers straight,mvp,apf,planner,ddpg] [--repeats 3]

The airspaces are the sweep's own (``sweep_capacity.py --n ...`` with its default densities and
seed): every cell of the class ``--uav-class``, ``--episodes`` episodes each, reset once. Each
controller flies them as the sweep does, with the airspace stages (``COMPACT_FACTORS``), first
without and then with the UAV stages (``UAV_COMPACT_FACTORS``). Reported: compile time apart, the
median run time of ``--repeats`` runs, their ratio, and how many per-UAV results differ (the
statuses must not; floats may differ in the last bits, as sums over fewer slots run in another
order). Prints a markdown table that can be pasted into docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxuam.evaluation.compaction import COMPACT_FACTORS, UAV_COMPACT_FACTORS
from jaxuam.evaluation.rollout import fly, reset_airspaces
from jaxuam.evaluation.tally import outcome_arrays
from jaxuam.sweep import cli
from jaxuam.sweep.batch import episode_key
from jaxuam.sweep.run import build_controllers, with_counts
from jaxuam.sweep.spec import base_params


def class_airspaces(spec, uav_class: int, episodes: int):
    """The class's limits, params and reset airspaces: every cell's first ``episodes`` episodes."""
    rows = [(n, d, e) for d in spec.densities for n in spec.ns
            if spec.uav_class(n) == uav_class for e in range(episodes)]
    if not rows:
        raise SystemExit(f"no N of --n falls in the UAV class {uav_class} "
                         f"(classes: {', '.join(map(str, spec.uav_classes))})")
    keys = jnp.asarray(np.stack([episode_key(spec.seed, n, d, e) for n, d, e in rows]))
    counts = jnp.asarray([[n, d.static, d.dynamic, d.ppz] for n, d, _ in rows], jnp.int32)
    limits, params = spec.class_limits(uav_class), with_counts(base_params(spec), counts)
    start = jax.block_until_ready(jax.jit(lambda k: reset_airspaces(limits, k, params))(keys))
    return limits, params, start


def timed(limits, params, start, controller, weights, compact_uavs, repeats: int) -> dict:
    """Compile and run one rollout ``repeats`` times: times (s) and its per-airspace outcomes."""
    flight = jax.jit(lambda s, w: outcome_arrays(fly(
        limits, controller, w, None, params, start=s, compact=COMPACT_FACTORS,
        compact_uavs=compact_uavs)))
    t0 = time.perf_counter()
    compiled = flight.lower(start, weights).compile()
    compile_s = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(start, weights))
        runs.append(time.perf_counter() - t0)
    return {"compile_s": compile_s, "run_s": statistics.median(runs),
            "out": {k: np.asarray(v) for k, v in out.items()}}


def main() -> None:
    """Measure and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", default="1..64", help="the sweep's --n (default 1..64)")
    ap.add_argument("--uav-class", type=int, default=64, help="UAV slots of the class flown")
    ap.add_argument("--episodes", type=int, default=2, help="episodes per cell")
    ap.add_argument("--controllers", default="straight,mvp,apf,planner,ddpg")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    spec = cli.spec_from_args(cli.parser().parse_args(
        ["--n", args.n, "--controllers", args.controllers, "--episodes", str(args.episodes)]))
    limits, params, start = class_airspaces(spec, args.uav_class, args.episodes)
    n_airspaces = int(start.time.shape[0])
    print(f"{n_airspaces} airspaces of {args.uav_class} UAV slots (--n {args.n}, "
          f"{args.episodes} episodes per cell); {jax.device_count()} {jax.default_backend()} "
          f"device(s); run time the median of {args.repeats}", flush=True)
    rows = []
    built = build_controllers(spec, cli.load_policies(spec, None))
    for label, (controller, weights) in zip(spec.controllers, built, strict=True):
        a = timed(limits, params, start, controller, weights, (), args.repeats)
        b = timed(limits, params, start, controller, weights, UAV_COMPACT_FACTORS, args.repeats)
        if not np.array_equal(a["out"]["status"], b["out"]["status"]):
            raise SystemExit(f"{label}: the UAV stages changed a status")
        differ = int(np.sum(a["out"]["flown_m"] != b["out"]["flown_m"]))
        rows.append(f"| {label} | {a['compile_s']:.1f} / {b['compile_s']:.1f} | "
                    f"{a['run_s']:.2f} / {b['run_s']:.2f} | {b['run_s'] / a['run_s']:.2f} | "
                    f"{differ} |")
        print(rows[-1], flush=True)
    print(f"\n| controller | compile s (airspace stages / + UAV stages {UAV_COMPACT_FACTORS}) | "
          "run s (same) | run ratio | flown_m differing (UAVs) |\n|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
