"""What a less noisy in-loop evaluation costs: one evaluation's time against its episodes per cell.

The in-loop evaluation (``training.inloop_eval``) flies the same fixed airspaces of every cell
of the training mixture every ``eval_every`` chunks; the kept policy is picked on it. At 16
episodes per cell a single-UAV stage's success at 93% has a 95% interval of +-12.5 points, so
the pick is a lottery (issue 43). This flies the shipped policy through the evaluation of a
mixture at several episode counts (airspaces per cell) and flight counts (UAV flights per cell,
at least: ``TrainConfig.eval_flights``) and prints, per pair: the airspaces flown, the compile
time (apart), the median run time of one evaluation over ``--repeats``, and the half-width of a
93% single-UAV stage's interval (Wald; one UAV per airspace there, so its flights are
independent).

    python benchmarks/bench_inloop_eval.py --stage separation --episodes 16,64,256
    python benchmarks/bench_inloop_eval.py --stage separation --episodes 16 --flights 256
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import jax
import numpy as np

from jaxuam.evaluation.intervals import Z95
from jaxuam.runtime.runio import PRETRAINED_DIR, load_policy_dir
from jaxuam.training.config import TrainConfig
from jaxuam.training.driver import build_groups
from jaxuam.training.inloop_eval import evaluate_greedy, make_eval_set

SUCCESS = 0.93
"""The single-UAV success whose interval half-width is printed (the pilot's ``ppz``/``dense``)."""


def time_one(policy, config: TrainConfig, groups: tuple, episodes: int, flights: int,
             repeats: int) -> dict:
    """Compile and run the in-loop evaluation of ``groups``.

    Each cell flies ``episodes`` airspaces, or more where ``flights`` asks for more flights.
    """
    evals = make_eval_set(groups, policy.net, episodes, config.seed, 1, flights)
    run = jax.jit(lambda p: evaluate_greedy(evals, p))
    t0 = time.perf_counter()
    compiled = run.lower(policy.params).compile()
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(policy.params))
        times.append(time.perf_counter() - t0)
    solo = max(episodes, flights)
    return {"airspaces": sum(len(g.cell_of_episode) for g in evals.groups),
            "cells": len(evals.cells), "compile_s": compile_s, "run_s": float(np.median(times)),
            "half_width_pts": 100 * Z95 * math.sqrt(SUCCESS * (1 - SUCCESS) / solo)}


def _counts(p: argparse.ArgumentParser, name: str, text: str, lo: int) -> list[int]:
    try:
        counts = [int(x) for x in text.split(",")]
    except ValueError:
        p.error(f"--{name}: integers, got {text!r}")
    if min(counts) < lo:
        p.error(f"--{name}: each >= {lo}")
    return counts


def main(argv: list[str] | None = None) -> int:
    """Print one markdown row per episode count."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--stage", default="separation", help="the training mixture evaluated")
    p.add_argument("--episodes", default="16,64,256", help="episodes per cell, comma-separated")
    p.add_argument("--flights", default="0", help="UAV flights per cell, at least, "
                   "comma-separated (0: the episodes alone)")
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)
    episodes = _counts(p, "episodes", args.episodes, 1)
    flights = _counts(p, "flights", args.flights, 0)
    if args.repeats < 1:
        p.error("--repeats >= 1")
    print(f"in-loop evaluation of the {args.stage} mixture, the shipped policy, "
          f"{jax.device_count()} device(s); run: median of {args.repeats}\n")
    print(f"| episodes per cell | flights per cell | airspaces | cells | compile (s) | "
          f"one evaluation (s) | +- at {SUCCESS:.0%}, single UAV (points) |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    policy = load_policy_dir(PRETRAINED_DIR)
    config = TrainConfig.for_stage(args.stage, obs_layout=policy.meta.get("obs_layout", "radar"),
                                   reward="route")
    groups = build_groups(config)
    for n in episodes:
        for f in flights:
            r = time_one(policy, config, groups, n, f, args.repeats)
            print(f"| {n} | {f} | {r['airspaces']} | {r['cells']} | {r['compile_s']:.1f} | "
                  f"{r['run_s']:.2f} | {r['half_width_pts']:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
