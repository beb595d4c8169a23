"""How much the capacity moves with the seed: several finished sweeps of the same cells, compared.

Reads each run folder's ``sweep.json`` or ``demand.json`` (the same loads, densities and
controllers, other seeds), reads every capacity again by the project's rule
(``jaxuam.sweep.capacity``, from the airspaces the file records), and prints per threshold, per
controller and density: each seed's capacity with its 95% interval; ``agree``, the pairs of seeds
(a, b) where a's value lies inside b's interval, of all ordered pairs; the intervals' mean
half-width; and ``resolution``, how finely the first-crossing rule of before could place a
crossing at the same spot: the half-width of the cell's success interval there over the success
curve's slope (a least-squares line over loads within ``SLOPE_WINDOW`` of it), in load units.

    python benchmarks/capacity_seeds.py runs/sweep-64-s0 runs/sweep-64-s1 runs/sweep-64-s2027
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from jaxuam.sweep.capacity import capacities, fit_curves
from jaxuam.sweep.spec import DEFAULT_THRESHOLDS

SLOPE_WINDOW = 10
"""Loads either side of the capacity over which the success curve's slope is fitted (N)."""


def resolution(rows: list[dict], key: tuple[str, str], load_key: str, at: float) -> float:
    """Half-width of the success interval of the cell nearest ``at`` over the curve's slope there."""
    cell = sorted((r for r in rows if (r["controller"], r["density"]) == key),
                  key=lambda r: r[load_key])
    loads = np.array([r[load_key] for r in cell], np.float64)
    i = int(np.argmin(np.abs(loads - at)))
    near = np.abs(loads - loads[i]) <= SLOPE_WINDOW
    if near.sum() < 3:
        return float("nan")
    success = np.array([r["success"]["rate"] for r in cell])
    slope = np.polyfit(loads[near], success[near], 1)[0]
    lo, hi = cell[i]["success"]["ci95"]
    return float((hi - lo) / 2 / abs(slope)) if slope < 0 else float("inf")


def read_run(folder: Path) -> tuple[dict, str, bool]:
    """A run's JSON record, its load key and whether its capacity is read in log load."""
    for name, key, log in (("sweep.json", "n_uavs", False),
                           ("demand.json", "demand_per_h_100km2", True)):
        path = folder / name
        if path.is_file():
            return json.loads(path.read_text()), key, log
    raise FileNotFoundError(f"no sweep.json or demand.json in {folder}")


def agreement(caps: list) -> tuple[int, int]:
    """Ordered pairs of seeds (a, b), a != b, whose a's point lies in b's interval; and all pairs."""
    pairs = [(a, b) for a in caps for b in caps if a is not b]
    return sum(b.contains(a.point) for a, b in pairs), len(pairs)


def half_width(cap) -> float:
    """Half the interval's width inside the swept range (load units)."""
    return (cap.inside(cap.hi) - cap.inside(cap.lo)) / 2


def main(argv: list[str] | None = None) -> int:
    """Print, per threshold, a markdown table of every row's capacities on every seed."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path, help="run folders (their sweep.json or demand.json)")
    args = p.parse_args(argv)
    try:
        runs = [read_run(folder) for folder in args.runs]
    except FileNotFoundError as err:
        print(f"capacity_seeds.py: error: {err}", file=sys.stderr)
        return 2
    seeds = [r["spec"]["seed"] for r, _, _ in runs]
    keys = list(dict.fromkeys((c["controller"], c["density"]) for c in runs[0][0]["cells"]))
    caps = [capacities(fit_curves(r["cells"], key, log), list(DEFAULT_THRESHOLDS))
            for r, key, log in runs]
    for t in DEFAULT_THRESHOLDS:
        print(f"\ncapacity at {t:g} [95% interval] on seeds {', '.join(map(str, seeds))}; agree: "
              "ordered pairs of seeds whose value lies inside the other's interval; half-width "
              "and resolution (the first-crossing rule's) in load units, mean over seeds\n")
        print("| controller | density | " + " | ".join(f"seed {s}" for s in seeds)
              + " | in range | agree | half-width | resolution |")
        print("|---|---|" + "---|" * (len(seeds) + 4))
        inside_rows = consistent_rows = 0
        for key in keys:
            row = [c[t][key] for c in caps]
            in_range = all(not (c.above_range or c.below_range) for c in row)
            hits, pairs = agreement(row)
            inside_rows += in_range
            consistent_rows += in_range and hits == pairs
            res = np.nanmean([resolution(r["cells"], key, k, c.value)
                              for (r, k, _), c in zip(runs, row, strict=True)])
            width = np.mean([half_width(c) for c in row])
            cells = " | ".join(c.label for c in row)
            res_s = "inf" if math.isinf(res) else f"{res:.1f}"
            print(f"| {key[0]} | {key[1]} | {cells} | {'yes' if in_range else 'no'} | "
                  f"{hits}/{pairs} | {width:.1f} | {res_s} |")
        print(f"\nat {t:g}: {consistent_rows} of the {inside_rows} rows inside the range on every "
              "seed have every seed's value inside every other seed's interval")
    return 0


if __name__ == "__main__":
    sys.exit(main())
