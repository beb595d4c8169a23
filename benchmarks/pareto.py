"""Is a new pilot a Pareto improvement on another? Both fly the same greedy episodes per stage.

    python benchmarks/pareto.py --policies releases/generalist,jaxuam/pretrained --seed 8128

Every policy (a policy or run folder) flies the same ``--episodes`` airspaces of every stage
(seed ``--seed``: use one no run trained or was selected on). Printed per stage: each policy's
success with its 95% interval by airspace (``evaluation.intervals.share_interval``) and its
UAV-UAV collision share; then, for every policy after the first, the paired difference of success
against the first on the same airspaces with its 95% interval (normal, the airspace the unit:
``paired_difference``) and the verdict the issue asks for: on a stage with traffic ``better``
where the whole interval is above 0, on a single-UAV stage ``at least`` where it reaches 0 (not
worse beyond the noise), else ``worse``/``not better``. ``--out`` keeps every number as JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from jaxuam.airspace.stages import make_stage, stage_names
from jaxuam.airspace.state import ABSENT
from jaxuam.evaluation.intervals import Z95, share_interval
from jaxuam.evaluation.tally import ended
from jaxuam.runtime.runio import RunError, load_policy_dir
from jaxuam.training.evaluate import stage_outcomes

STAGES = ("free", "ppz", "dense", "crossing", "traffic", "traffic40")
"""The stages the issue's Pareto check names."""


def per_airspace(out: dict) -> dict[str, np.ndarray]:
    """(K,) flights, arrivals and UAV-UAV collisions of each airspace."""
    status = out["status"]
    return {"flights": np.sum(status != ABSENT, axis=1).astype(float),
            "arrived": np.sum(ended(status, "success"), axis=1).astype(float),
            "uav": np.sum(np.asarray(out["collided_uav"]) & (status != ABSENT), axis=1).astype(float)}


def paired_difference(new: np.ndarray, old: np.ndarray,
                      flights: np.ndarray) -> tuple[float, float, float]:
    """``(d, lo, hi)``: the success difference over airspaces both flew, and its 95% interval.

    ``d = sum(new - old) / sum(flights)`` (arrivals per airspace); the interval is normal on the
    between-airspace variance of the difference, so the airspace is the unit.
    """
    diff, total, k = new - old, float(flights.sum()), len(flights)
    d = float(diff.sum()) / total
    resid = diff - d * flights
    se = math.sqrt(k / max(k - 1, 1) * float(np.sum(resid * resid))) / total
    return d, d - Z95 * se, d + Z95 * se


def verdict(stage: str, lo: float, hi: float) -> str:
    """``better``/``not better`` on a stage with traffic, ``at least``/``worse`` on one UAV."""
    traffic = int(make_stage(stage)[1].scenario.n_uavs) > 1
    if traffic:
        return "better" if lo > 0 else "not better"
    return "at least" if hi >= 0 else "worse"


def main(argv: list[str] | None = None) -> int:
    """Fly every policy on every stage; print the table and the verdicts."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policies", required=True, help="comma list of policy or run folders; the "
                   "first is the reference")
    p.add_argument("--stages", default=",".join(STAGES))
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--out", default=None, help="a JSON file for every number")
    args = p.parse_args(argv)
    folders = [Path(x) for x in args.policies.split(",") if x]
    if args.out and Path(args.out).exists():
        p.error(f"--out {args.out} exists; give a new file")
    if len(folders) < 2 or args.episodes < 2:
        p.error("--policies: at least two; --episodes >= 2")
    try:
        policies = [load_policy_dir(f) for f in folders]
    except RunError as err:
        p.error(str(err))
    stages = [s for s in args.stages.split(",") if s]
    unknown = [s for s in stages if s not in stage_names(mixture=False)]
    if unknown or not stages:
        p.error(f"--stages: {', '.join(unknown) or 'none given'}; choose from "
                f"{', '.join(stage_names(mixture=False))}")
    print(f"{args.episodes} greedy airspaces per stage, seed {args.seed}; the reference: "
          f"{folders[0]}\n")
    print("| stage | " + " | ".join(str(f) for f in folders) + " | "
          + " | ".join(f"{f} - {folders[0]}" for f in folders[1:]) + " |")
    print("|---|" + "---|" * (2 * len(folders) - 1))
    results = {}
    for stage in stages:
        rows = [per_airspace(stage_outcomes(pol.params, pol.net, stage, args.episodes, args.seed))
                for pol in policies]
        cells, entry = [], {"policies": [], "differences": []}
        for r in rows:
            lo, hi, _ = share_interval(r["arrived"], r["flights"])
            rate, uav = r["arrived"].sum() / r["flights"].sum(), r["uav"].sum() / r["flights"].sum()
            cells.append(f"{rate:.1%} [{lo:.1%}, {hi:.1%}], UAV-UAV {uav:.1%}")
            entry["policies"].append({"success": rate, "ci95": [lo, hi], "collision_uav": uav})
        for r in rows[1:]:
            d, lo, hi = paired_difference(r["arrived"], rows[0]["arrived"], rows[0]["flights"])
            v = verdict(stage, lo, hi)
            cells.append(f"{100 * d:+.1f} pts [{100 * lo:+.1f}, {100 * hi:+.1f}]: {v}")
            entry["differences"].append({"d": d, "ci95": [lo, hi], "verdict": v})
        results[stage] = entry
        print(f"| `{stage}` | " + " | ".join(cells) + " |", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps({"seed": args.seed, "episodes": args.episodes,
                                              "policies": [str(f) for f in folders],
                                              "stages": results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
