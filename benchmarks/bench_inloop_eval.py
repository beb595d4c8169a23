"""What a less noisy in-loop evaluation costs: one evaluation's time against its episodes per cell.

The in-loop evaluation (``training.inloop_eval``) flies the same fixed airspaces of every cell
of the training mixture every ``eval_every`` chunks; the kept policy is picked on it. At 16
episodes per cell a single-UAV stage's success at 93% has a 95% interval of +-12.5 points, so
the pick is a lottery (issue 43). This flies the shipped policy through the evaluation of a
mixture at several episode counts and prints, per count: the compile time (apart), the median
run time of one evaluation over ``--repeats``, and the half-width of a 93% stage's interval
(Wald, flights independent: one UAV per airspace in the single-UAV stages).

    python benchmarks/bench_inloop_eval.py --stage separation --episodes 16,64,256
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import jax
import numpy as np

from jaxuam.runtime.runio import PRETRAINED_DIR, load_policy_dir
from jaxuam.training.config import TrainConfig
from jaxuam.training.driver import build_groups
from jaxuam.training.inloop_eval import evaluate_greedy, make_eval_set

SUCCESS = 0.93
"""The single-UAV success whose interval half-width is printed (the pilot's ``ppz``/``dense``)."""


def time_one(policy, config: TrainConfig, groups: tuple, episodes: int, repeats: int) -> dict:
    """Compile and run the in-loop evaluation of ``groups`` at ``episodes`` per cell."""
    evals = make_eval_set(groups, policy.net, episodes, config.seed, 1)
    run = jax.jit(lambda p: evaluate_greedy(evals, p))
    t0 = time.perf_counter()
    compiled = run.lower(policy.params).compile()
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(policy.params))
        times.append(time.perf_counter() - t0)
    return {"episodes": episodes, "cells": len(evals.cells), "compile_s": compile_s,
            "run_s": float(np.median(times)),
            "half_width_pts": 100 * 1.96 * math.sqrt(SUCCESS * (1 - SUCCESS) / episodes)}


def main(argv: list[str] | None = None) -> int:
    """Print one markdown row per episode count."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--stage", default="separation", help="the training mixture evaluated")
    p.add_argument("--episodes", default="16,64,256", help="episodes per cell, comma-separated")
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)
    try:
        counts = [int(x) for x in args.episodes.split(",")]
    except ValueError:
        p.error(f"--episodes: integers, got {args.episodes!r}")
    if not counts or min(counts) < 1 or args.repeats < 1:
        p.error("--episodes >= 1 each, --repeats >= 1")
    print(f"in-loop evaluation of the {args.stage} mixture, the shipped policy, "
          f"{jax.device_count()} device(s); run: median of {args.repeats}\n")
    print(f"| episodes per cell | cells | compile (s) | one evaluation (s) | +- at {SUCCESS:.0%} "
          "(points) |")
    print("|---:|---:|---:|---:|---:|")
    policy = load_policy_dir(PRETRAINED_DIR)
    config = TrainConfig.for_stage(args.stage, obs_layout=policy.meta.get("obs_layout", "radar"),
                                   reward="route")
    groups = build_groups(config)
    for n in counts:
        r = time_one(policy, config, groups, n, args.repeats)
        print(f"| {n} | {r['cells']} | {r['compile_s']:.1f} | {r['run_s']:.2f} | "
              f"{r['half_width_pts']:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
