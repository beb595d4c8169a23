"""Demo: fly a baseline controller (straight flight by default) in every stage; how flights ended.

``python -m jaxuam.demo [--airspaces 1000] [--seed 0] [--controller straight]``. The table it
prints is the "how often does a straight flight fail" table of ``docs/model.md``: obstacles and
PPZs are placed to stand in the way, so a controller that ignores them must fail often in ``ppz``
and ``dense``.
"""

from __future__ import annotations

import argparse
import sys
import time

import jax

from jaxuam.airspace.stages import STAGES, make_stage
from jaxuam.control import REGISTRY, controller_names, make_controller
from jaxuam.evaluation.rollout import make_rollout
from jaxuam.evaluation.tally import tally_flown
from jaxuam.runtime.cli import HelpFormatter

PROG = "python -m jaxuam.demo"


def parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    baselines = [n for n in controller_names() if not REGISTRY[n].needs_policy]
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0],
                                formatter_class=HelpFormatter)
    p.add_argument("--airspaces", type=int, default=1000, help="airspaces per stage")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed")
    p.add_argument("--controller", default="straight", choices=baselines, help="who flies")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the demo; returns the exit status."""
    p = parser()
    args = p.parse_args(argv)
    if args.airspaces < 1:
        p.error("--airspaces must be >= 1")
    controller, weights = make_controller(args.controller)
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; {args.airspaces} airspaces per stage; "
          f"{args.controller} controller\n")
    print("| stage | UAVs/airspace | arrived | collided | entered PPZ | exited | timed out | "
          "flight fails | wall s |")
    print("|---|---|---|---|---|---|---|---|---|")
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.airspaces)
    for stage in STAGES:
        limits, params = make_stage(stage)
        t0 = time.perf_counter()
        r = tally_flown(make_rollout(limits, controller)(keys, params, weights), params)
        wall = time.perf_counter() - t0
        print(f"| {stage} | {int(params.scenario.n_uavs)} | {r['success']['rate']:.1%} | "
              f"{r['collision']['rate']:.1%} | {r['ppz_entry']['rate']:.1%} | {r['exit']['rate']:.1%} | "
              f"{r['timeout']['rate']:.1%} | {1 - r['success']['rate']:.1%} | {wall:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
