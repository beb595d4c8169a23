"""Coverage of the capacity's 95% interval by simulation: how often it holds the true crossing.

A synthetic success curve with a known crossing of the threshold is drawn as a sweep would see it:
each cell of N UAVs holds the sweep's airspaces (``ceil(flights / N)``, at least the minimum), and
each airspace's flights share its fate (its success probability drawn from a beta law around the
curve with intra-airspace correlation ``--icc``: design effect ``1 + (N - 1) icc``, 1.3-2.8 at
N = 64 in the real sweeps for ICC 0.005-0.03). Each replication is read by the project's own rule
(``jaxuam.sweep.capacity``, the same bootstrap); the coverage is the share of replications whose
interval holds the true crossing, with its own 95% interval (Wilson, over replications).

    python benchmarks/capacity_coverage.py                       # 1,000 replications per curve
    python benchmarks/capacity_coverage.py --replications 200 --curves steep
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass

import numpy as np

from jaxuam.evaluation.intervals import share_interval, wilson_interval
from jaxuam.sweep.capacity import BOOTSTRAP_REPLICATES, fit_curve, read_capacity
from jaxuam.sweep.spec import DEFAULT_FLIGHTS, MIN_EPISODES


@dataclass(frozen=True)
class SyntheticCurve:
    """A success curve s(N) = top - drop / (1 + exp(-(N - mid) / scale)), falling with N."""

    name: str
    top: float
    drop: float
    mid: float
    scale: float

    def success(self, n: np.ndarray) -> np.ndarray:
        """The true success probability at ``n`` UAVs."""
        return self.top - self.drop / (1.0 + np.exp(-(np.asarray(n, np.float64) - self.mid)
                                                     / self.scale))

    def crossing(self, threshold: float) -> float:
        """The N at which the curve equals ``threshold`` (it must cross inside its range)."""
        share = (self.top - threshold) / self.drop
        return self.mid + self.scale * math.log(share / (1.0 - share))


CURVES = {
    # The learned pilot's shape: near 1 alone, falling by about 0.5 points per UAV at 0.95.
    "steep": SyntheticCurve("steep", 0.995, 0.30, 30.0, 8.0),
    # MVP's and the planner's: falling by 0.1 points per UAV where it crosses 0.95 (N = 40).
    "shallow": SyntheticCurve("shallow", 0.99, 0.08, 40.0, 20.0),
    # The flattest the sweeps show: 0.04 points per UAV at 0.95 (N = 40).
    "flat": SyntheticCurve("flat", 0.97, 0.04, 40.0, 25.0),
}


def cell_sizes(ns: np.ndarray, flights: int = DEFAULT_FLIGHTS,
               min_airspaces: int = MIN_EPISODES) -> np.ndarray:
    """Airspaces per cell, as a sweep sized by flights gives them (``SweepSpec.episodes_of``)."""
    return np.maximum(-(-flights // ns), min_airspaces)


def draw_cells(curve: SyntheticCurve, ns: np.ndarray, icc: float,
               rng: np.random.Generator) -> list[dict]:
    """One sweep's cells of ``curve``: each airspace's arrivals and flights, and the cells' deff."""
    cells = []
    for n, k in zip(ns, cell_sizes(ns), strict=True):
        s = float(curve.success(n))
        phi = (1.0 - icc) / icc
        q = rng.beta(s * phi, (1.0 - s) * phi, size=k)
        hits = rng.binomial(int(n), q)
        flights = np.full(k, int(n))
        cells.append({"hits": hits, "flights": flights,
                      "deff": share_interval(hits, flights)[2]})
    return cells


def coverage(curve: SyntheticCurve, ns: np.ndarray, threshold: float, icc: float,
             replications: int, boot: int, seed: int = 0) -> dict:
    """Replications of ``curve`` read by the capacity rule: coverage, widths, misses by side."""
    truth = curve.crossing(threshold)
    rng = np.random.default_rng(seed)
    covered, widths, low, high, points = 0, [], 0, 0, []
    for rep in range(replications):
        cells = draw_cells(curve, ns, icc, rng)
        fitted = fit_curve(ns, cells, np.array([c["deff"] for c in cells]), False,
                           replicates=boot, seed=rep)
        cap = read_capacity(fitted, threshold)
        inside = cap.contains(truth)
        covered += inside
        low += (not inside) and cap.point < truth
        high += (not inside) and cap.point > truth
        widths.append(cap.inside(cap.hi) - cap.inside(cap.lo))
        points.append(cap.value)
    lo, hi = wilson_interval(covered, replications)
    return {"curve": curve.name, "truth": truth, "coverage": covered / replications,
            "coverage_ci95": (lo, hi), "misses_low": low, "misses_high": high,
            "median_width": float(np.median(widths)), "point_sd": float(np.std(points)),
            "replications": replications}


def main(argv: list[str] | None = None) -> int:
    """Print each curve's coverage as a markdown table row."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--replications", type=int, default=1000, help="simulated sweeps per curve")
    p.add_argument("--boot", type=int, default=BOOTSTRAP_REPLICATES,
                   help="bootstrap resamples per replication (the sweeps' own by default)")
    p.add_argument("--curves", default=",".join(CURVES), help=f"of {', '.join(CURVES)}")
    p.add_argument("--n-max", type=int, default=64, help="the grid is N = 1..n_max")
    p.add_argument("--threshold", type=float, default=0.95)
    p.add_argument("--icc", type=float, default=0.02,
                   help="intra-airspace correlation of success (design effect 1 + (N - 1) icc)")
    args = p.parse_args(argv)
    names = [c for c in args.curves.split(",") if c]
    if not names or any(c not in CURVES for c in names):
        p.error(f"--curves: choose from {', '.join(CURVES)}")
    if args.replications < 1 or args.boot < 10 or args.n_max < 2 or not 0 < args.icc < 1:
        p.error("--replications >= 1, --boot >= 10, --n-max >= 2, --icc in (0, 1)")
    ns = np.arange(1, args.n_max + 1)
    print(f"capacity interval coverage: N = 1..{args.n_max}, {DEFAULT_FLIGHTS} flights per cell "
          f"(at least {MIN_EPISODES} airspaces), ICC {args.icc:g}, threshold {args.threshold:g}, "
          f"{args.replications} replications, {args.boot} bootstrap resamples each\n")
    print("| curve | true crossing | coverage | its 95% interval | misses low / high "
          "| median width (UAVs) | sd of the point (UAVs) | seconds |")
    print("|---|---:|---:|---|---|---:|---:|---:|")
    for name in names:
        t0 = time.perf_counter()
        r = coverage(CURVES[name], ns, args.threshold, args.icc, args.replications, args.boot)
        lo, hi = r["coverage_ci95"]
        print(f"| {name} | {r['truth']:.2f} | {100 * r['coverage']:.1f}% | "
              f"{100 * lo:.1f}-{100 * hi:.1f}% | {r['misses_low']} / {r['misses_high']} | "
              f"{r['median_width']:.1f} | {r['point_sd']:.2f} | {time.perf_counter() - t0:.0f} |",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
