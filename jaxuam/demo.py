"""Demo: fly the straight-line controller in every stage and print how the flights ended.

``python -m jaxuam.demo [--airspaces 1000] [--seed 0]``. The table it prints is the README's
"how often does a straight flight fail" table: obstacles and PPZs are placed to stand in the way,
so a controller that ignores them must fail often in ``ppz`` and ``dense``.
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import numpy as np

from jaxuam.airspace.state import ABSENT, STATUS_NAMES
from jaxuam.config import STAGES, make_stage
from jaxuam.control import straight
from jaxuam.rollout import make_rollout


def outcome_shares(status: np.ndarray) -> dict[str, float]:
    """Share of present UAVs in each end state, from final statuses (any shape)."""
    present = status != ABSENT
    n = max(int(present.sum()), 1)
    return {STATUS_NAMES[c]: float(((status == c) & present).sum()) / n for c in range(ABSENT)}


def main(argv: list[str] | None = None) -> int:
    """Run the demo; returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--airspaces", type=int, default=1000, help="airspaces per stage (default 1000)")
    parser.add_argument("--seed", type=int, default=0, help="PRNG seed (default 0)")
    args = parser.parse_args(argv)
    if args.airspaces < 1:
        parser.error("--airspaces must be >= 1")
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; {args.airspaces} airspaces per stage; "
          "straight-line controller (no avoidance)\n")
    print("| stage | UAVs/airspace | arrived | collided | entered PPZ | exited | timed out | "
          "straight flight fails | wall s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for stage in STAGES:
        limits, params = make_stage(stage)
        rollout = make_rollout(limits, straight, args.airspaces)
        t0 = time.perf_counter()
        result = rollout(jax.random.PRNGKey(args.seed), params)
        status = np.asarray(result.state.status)
        wall = time.perf_counter() - t0
        s = outcome_shares(status)
        print(f"| {stage} | {int(params.scenario.n_uavs)} | {s['arrived']:.1%} | {s['collided']:.1%} | "
              f"{s['entered_ppz']:.1%} | {s['exited']:.1%} | {s['timed_out']:.1%} | "
              f"{1 - s['arrived']:.1%} | {wall:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
