"""How much the capacity moves with the seed: several finished sweeps of the same cells, compared.

Reads each run folder's ``sweep.json`` (the same N, densities and controllers, other seeds) and
prints, per controller and density, the capacity at each threshold on every seed, twice: with the
intervals the sweep holds (by airspace, ``jaxuam.evaluation.intervals``) and with Wilson's
interval over the flights as if they were independent (the rule before issue 31), on the same
episodes. ``resolution`` is how finely a crossing can be placed at all: the half-width of the
success interval at the capacity over the success curve's slope there (a least-squares line over
N within 10 of the capacity), in UAVs.

    python benchmarks/capacity_seeds.py runs/sweep-64-s0 runs/sweep-64-s1 runs/sweep-64-s7919
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
from pathlib import Path

import numpy as np

from jaxuam.evaluation.intervals import wilson_interval
from jaxuam.sweep.spec import DEFAULT_THRESHOLDS
from jaxuam.sweep.stats import capacity

SLOPE_WINDOW = 10
"""N either side of the capacity over which the success curve's slope is fitted."""


def flight_wilson(rows: list[dict]) -> list[dict]:
    """``rows`` with every success interval replaced by Wilson's over the flights."""
    out = copy.deepcopy(rows)
    for r in out:
        r["success"]["ci95"] = list(wilson_interval(r["success"]["count"], r["uav_flights"]))
    return out


def resolution(rows: list[dict], key: tuple[str, str], cap: int) -> float:
    """Half-width of the success interval at ``cap`` over the curve's slope there, UAVs."""
    cell = sorted((r for r in rows if (r["controller"], r["density"]) == key),
                  key=lambda r: r["n_uavs"])
    ns = np.array([r["n_uavs"] for r in cell])
    at = int(np.argmin(np.abs(ns - max(cap, ns[0]))))
    near = np.abs(ns - ns[at]) <= SLOPE_WINDOW
    if near.sum() < 3:
        return float("nan")
    success = np.array([r["success"]["rate"] for r in cell])
    slope = np.polyfit(ns[near], success[near], 1)[0]
    lo, hi = cell[at]["success"]["ci95"]
    return float((hi - lo) / 2 / abs(slope)) if slope < 0 else float("inf")


def main(argv: list[str] | None = None) -> int:
    """Print the capacities of every run, per controller and density, as a markdown table."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path, help="sweep run folders (their sweep.json)")
    args = p.parse_args(argv)
    runs = []
    for folder in args.runs:
        path = folder / "sweep.json"
        if not path.is_file():
            print(f"capacity_seeds.py: error: no sweep.json in {folder}", file=sys.stderr)
            return 2
        runs.append(json.loads(path.read_text()))
    seeds = [r["spec"]["seed"] for r in runs]
    keys = list(dict.fromkeys((c["controller"], c["density"]) for c in runs[0]["cells"]))
    for t in DEFAULT_THRESHOLDS:
        by_airspace = [capacity(r["cells"], t) for r in runs]
        by_flight = [capacity(flight_wilson(r["cells"]), t) for r in runs]
        print(f"\ncapacity at {t:g} (by airspace / flights as independent) on seeds "
              f"{', '.join(map(str, seeds))}; spread = largest - smallest; resolution in UAVs "
              f"(by airspace, mean over seeds)\n")
        print("| controller | density | " + " | ".join(f"seed {s}" for s in seeds)
              + " | spread | resolution |")
        print("|---|---|" + "---|" * (len(seeds) + 2))
        for key in keys:
            caps = [c[key] for c in by_airspace]
            olds = [c[key] for c in by_flight]
            spread = max(c.n_uavs for c in caps) - min(c.n_uavs for c in caps)
            spread_old = max(c.n_uavs for c in olds) - min(c.n_uavs for c in olds)
            res = np.mean([resolution(r["cells"], key, c.n_uavs)
                           for r, c in zip(runs, caps, strict=True)])
            cells = " | ".join(f"{c.label} / {o.label}" for c, o in zip(caps, olds, strict=True))
            print(f"| {key[0]} | {key[1]} | {cells} | {spread} / {spread_old} | {res:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
