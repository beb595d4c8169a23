"""The capacity: where a fitted, non-increasing success curve crosses the threshold, with its interval.

One rule for every sweep (the burst sweep over N, the demand sweep over flights per hour, map
sweeps): per (controller, density),

1. **Fit.** UAV success against load by weighted antitonic (non-increasing) regression of the
   cells' success rates (pool-adjacent-violators), each cell weighted by its effective flights
   (flights over the design effect of its interval by airspace, ``evaluation.intervals``). The
   curve between cells is the straight line through the fitted values, in the load's own axis
   (``log_load``: in log demand, as the demand figures draw it).
2. **Read.** The capacity is the largest load at which the fitted curve is at or above the
   threshold: where it crosses, or ``>= top`` when it never falls below it inside the swept range,
   or ``< bottom`` when it is below it already at the smallest load.
3. **Interval.** A cluster bootstrap: each cell's airspaces (the unit that is independent) are
   resampled with replacement, ``BOOTSTRAP_REPLICATES`` times, the curve refitted and read again;
   the 95% interval is the 2.5% and 97.5% percentiles of those capacities (a replicate read outside
   the range counts as beyond its end, so an interval end may itself be ``< bottom`` or
   ``>= top``). The draws are seeded (``BOOTSTRAP_SEED`` and the cell's index), so the same sweep
   gives the same interval on any machine. Its coverage is checked by simulation
   (``benchmarks/capacity_coverage.py``). Why this rule: ``docs/design.md``, "The capacity".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from jaxuam.evaluation.tally import BY_AIRSPACE

RULE = "antitonic fit, cluster bootstrap"
"""The rule's name, recorded with every capacity."""

BOOTSTRAP_REPLICATES = 2000
"""Bootstrap resamples per (controller, density). The 2.5% percentile of B resamples is itself
the 2.5 +- 100 sqrt(0.025 x 0.975 / B) percentile of the bootstrap law: +-0.35 points at 2000."""

BOOTSTRAP_SEED = 0
"""Seed of the resampling (with each cell's index along the load)."""

WORDS = ("capacity [95% interval] = where the fitted non-increasing success curve crosses the "
         "threshold (sweep.capacity: bootstrap over airspaces; >=X: above the swept range, <X: "
         "below it)")
"""The line above every capacity table, the burst and the demand sweep's."""

LEVEL = 0.95
"""Confidence level of the capacity's interval (and of the fitted curve's band)."""

CHUNK = 250
"""Bootstrap fits computed at once (bounds the memory of the min-max formula: CHUNK x J x J)."""


def antitonic(y: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted least-squares non-increasing fit of ``y`` (..., J) with weights ``w`` (J,) > 0.

    The min-max formula of isotonic regression, f_i = min_{j <= i} max_{k >= i} mean_w(y_j..y_k),
    computed at once for every leading index (O(J^2) each, no Python loop over the batch); it
    equals the pool-adjacent-violators fit.
    """
    y = np.asarray(y, np.float64)
    w = np.asarray(w, np.float64)
    pad = [(0, 0)] * (y.ndim - 1) + [(1, 0)]
    s = np.pad(np.cumsum(w * y, axis=-1), pad)
    c = np.pad(np.cumsum(w), (1, 0))
    j = np.arange(len(w))
    upper = j[:, None] <= j[None, :]                                # (j, k): k >= j
    span = np.where(upper, c[None, 1:] - c[:-1, None], 1.0)
    mean = (s[..., None, 1:] - s[..., :-1, None]) / span            # (..., j, k)
    mean = np.where(upper, mean, -np.inf)
    tail_max = np.flip(np.maximum.accumulate(np.flip(mean, -1), axis=-1), -1)  # max over k >= i
    return np.where(upper, tail_max, np.inf).min(axis=-2)           # min over j <= i


def crossing(loads: np.ndarray, fit: np.ndarray, threshold: float, log_load: bool) -> np.ndarray:
    """Largest load at which the piecewise-linear curve through ``fit`` (..., J) is >= threshold.

    ``+inf`` where the curve never falls below the threshold in the range, ``-inf`` where it is
    below it at the smallest load. ``fit`` must be non-increasing along its last axis.
    """
    x = np.log(loads) if log_load else np.asarray(loads, np.float64)
    fit = np.asarray(fit, np.float64)
    at_or_above = np.sum(fit >= threshold, axis=-1)                 # the first ones, by monotony
    i = np.clip(at_or_above - 1, 0, len(x) - 2)
    f0 = np.take_along_axis(fit, i[..., None], -1)[..., 0]
    f1 = np.take_along_axis(fit, (i + 1)[..., None], -1)[..., 0]
    share = np.where(f0 > f1, (f0 - threshold) / np.where(f0 > f1, f0 - f1, 1.0), 0.0)
    cross = x[i] + np.clip(share, 0.0, 1.0) * (x[i + 1] - x[i])
    cross = np.exp(cross) if log_load else cross
    return np.where(at_or_above == len(x), np.inf, np.where(at_or_above == 0, -np.inf, cross))


@dataclass(frozen=True)
class Curve:
    """One (controller, density)'s fitted success curve and its bootstrap replicates.

    Attributes:
        loads: the swept loads, ascending (N, or flights per hour per 100 km²), (J,).
        rate: each cell's success rate; ``weight``: its effective flights (flights / deff).
        fit: the fitted non-increasing curve at the loads.
        replicates: (B, J) the fits of the bootstrap resamples.
        log_load: the curve is read in log load between cells.
    """

    loads: np.ndarray
    rate: np.ndarray
    weight: np.ndarray
    fit: np.ndarray
    replicates: np.ndarray
    log_load: bool

    def band(self, level: float = LEVEL) -> tuple[np.ndarray, np.ndarray]:
        """Pointwise percentile band of the fitted curve at the loads."""
        tail = (1.0 - level) / 2
        return (np.quantile(self.replicates, tail, axis=0),
                np.quantile(self.replicates, 1.0 - tail, axis=0))


def resampled_rates(hits: np.ndarray, flights: np.ndarray, replicates: int,
                    rng: np.random.Generator) -> np.ndarray:
    """Success rates of ``replicates`` resamples (with replacement) of a cell's K airspaces.

    Drawn as how often each distinct (arrivals, flights) pair of airspaces is picked (a
    multinomial of K draws), which is the same law as drawing K airspace indices, in
    O(distinct pairs) per replicate instead of O(K).
    """
    pairs, counts = np.unique(np.stack([hits, flights], axis=1), axis=0, return_counts=True)
    picked = rng.multinomial(len(hits), counts / counts.sum(), size=replicates)  # (B, distinct)
    return (picked @ pairs[:, 0]) / np.maximum(picked @ pairs[:, 1], 1.0)


def fit_curve(loads: np.ndarray, by_airspace: list[dict], deffs: np.ndarray, log_load: bool,
              replicates: int = BOOTSTRAP_REPLICATES, seed: int = BOOTSTRAP_SEED) -> Curve:
    """Fit one success curve from each cell's airspaces (``tally.success_by_airspace``).

    ``loads`` (J,) ascending and distinct; ``deffs`` (J,) the cells' design effects of success.
    Cells without flights are left out; at least two must remain (``ValueError``).
    """
    hits = [np.asarray(a["hits"], np.float64) for a in by_airspace]
    flights = [np.asarray(a["flights"], np.float64) for a in by_airspace]
    keep = np.array([f.sum() > 0 for f in flights])
    if keep.sum() < 2:
        raise ValueError(f"a capacity needs at least two cells with flights; the loads "
                         f"{np.asarray(loads).tolist()} have {int(keep.sum())}")
    loads = np.asarray(loads, np.float64)[keep]
    hits = [h for h, k in zip(hits, keep, strict=True) if k]
    flights = [f for f, k in zip(flights, keep, strict=True) if k]
    total = np.array([f.sum() for f in flights])
    rate = np.array([h.sum() for h in hits]) / total
    weight = total / np.maximum(np.asarray(deffs, np.float64)[keep], 1.0)
    draws = np.stack([resampled_rates(h, f, replicates, np.random.default_rng([seed, j]))
                      for j, (h, f) in enumerate(zip(hits, flights, strict=True))], axis=1)
    fits = np.concatenate([antitonic(draws[i:i + CHUNK], weight)
                           for i in range(0, replicates, CHUNK)])
    return Curve(loads, rate, weight, antitonic(rate, weight), fits, log_load)


@dataclass(frozen=True)
class Capacity:
    """The capacity of one (controller, density) at one threshold, with its 95% interval.

    ``point``, ``lo``, ``hi`` are loads (N, or flights per hour per 100 km²), or ``+inf`` /
    ``-inf`` where they lie beyond the swept range ``bottom`` .. ``top``: ``+inf`` where the
    fitted curve stays at or above the threshold up to ``top`` (the capacity is at least
    ``top``), ``-inf`` where it is below it already at ``bottom`` (less than ``bottom``).
    """

    point: float
    lo: float
    hi: float
    bottom: float
    top: float
    threshold: float

    @property
    def above_range(self) -> bool:
        """The capacity is at least the largest swept load (not found inside the range)."""
        return self.point == math.inf

    @property
    def below_range(self) -> bool:
        """The capacity is less than the smallest swept load."""
        return self.point == -math.inf

    @property
    def value(self) -> float:
        """``point`` held to the swept range (its end where it lies beyond)."""
        return self.inside(self.point)

    def inside(self, v: float) -> float:
        """``v`` held to the swept range."""
        return float(np.clip(v, self.bottom, self.top))

    def _fmt(self, v: float) -> str:
        if v == math.inf:
            return f">={self.top:g}"
        if v == -math.inf:
            return f"<{self.bottom:g}"
        return f"{v:.1f}" if abs(v) < 10 else f"{v:.0f}"

    @property
    def label(self) -> str:
        """``23 [18, 30]``; ``>=64 [51, >=64]`` above the range; ``<1 [<1, 1.4]`` below it."""
        return f"{self._fmt(self.point)} [{self._fmt(self.lo)}, {self._fmt(self.hi)}]"

    def contains(self, v: float) -> bool:
        """Whether the load ``v`` (or +-inf beyond the range) lies inside the interval."""
        return self.lo <= v <= self.hi

    def to_json(self) -> dict:
        """The ``sweep.json`` / ``demand.json`` entry (with the controller and density added).

        ``value``, ``lo``, ``hi`` held to the swept range, each with flags for beyond its ends.
        """
        out: dict = {"rule": RULE, "label": self.label}
        for name, v in (("value", self.point), ("lo", self.lo), ("hi", self.hi)):
            prefix = "" if name == "value" else f"{name}_"
            out[name] = self.inside(v)
            out[f"{prefix}above_range"] = v == math.inf
            out[f"{prefix}below_range"] = v == -math.inf
        return out


def read_capacity(curve: Curve, threshold: float, level: float = LEVEL) -> Capacity:
    """The ``Capacity`` of a fitted ``curve`` at ``threshold`` (percentile interval at ``level``)."""
    point = float(crossing(curve.loads, curve.fit, threshold, curve.log_load))
    boot = crossing(curve.loads, curve.replicates, threshold, curve.log_load)
    tail = (1.0 - level) / 2
    lo, hi = (float(np.quantile(boot, q, method="inverted_cdf")) for q in (tail, 1.0 - tail))
    return Capacity(point, lo, hi, float(curve.loads[0]), float(curve.loads[-1]), threshold)


def fit_curves(rows: list[dict], load_key: str, log_load: bool = False) -> dict[tuple[str, str], Curve]:
    """Per (controller, density) of a sweep's cell rows: its fitted success ``Curve``.

    ``load_key``: the rows' load (``n_uavs``, ``demand_per_h_100km2``); each row carries its
    airspaces' arrivals (``tally.BY_AIRSPACE``) and its success's design effect. A (controller,
    density) with fewer than two cells with flights has no curve, and so no capacity (a demand
    sweep's window may measure no flight; ``missing`` names them).
    """
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["controller"], r["density"]), []).append(r)
    curves = {}
    for key, group in groups.items():
        group = sorted(group, key=lambda r: r[load_key])
        loads = np.array([r[load_key] for r in group], np.float64)
        if len(loads) < 2 or np.any(np.diff(loads) <= 0):
            raise ValueError(f"a capacity needs at least two distinct loads per controller and "
                             f"density; {key} has {loads.tolist()}")
        if sum(sum(r[BY_AIRSPACE]["flights"]) > 0 for r in group) < 2:
            continue
        curves[key] = fit_curve(loads, [r[BY_AIRSPACE] for r in group],
                                np.array([r["success"]["deff"] for r in group]), log_load)
    return curves


def missing(rows: list[dict], curves: dict[tuple[str, str], Curve]) -> list[str]:
    """One line per (controller, density) of ``rows`` that ``fit_curves`` could not fit."""
    keys = dict.fromkeys((r["controller"], r["density"]) for r in rows)
    return [f"no capacity for {c} at {d}: fewer than two of its cells measured a flight "
            f"(a longer --hours measures more)" for c, d in keys if (c, d) not in curves]


def capacities(curves: dict[tuple[str, str], Curve],
               thresholds: list[float]) -> dict[float, dict[tuple[str, str], Capacity]]:
    """Per threshold, per (controller, density): its ``Capacity`` (the same bootstrap for all)."""
    return {t: {key: read_capacity(c, t) for key, c in curves.items()} for t in thresholds}


def capacity_json(caps: dict[float, dict[tuple[str, str], Capacity]]) -> dict:
    """``{"0.8": [{controller, density, value, lo, hi, rule, flags...}, ...], ...}``."""
    return {f"{t:g}": [{"controller": c, "density": d, **v.to_json()}
                       for (c, d), v in by_key.items()] for t, by_key in caps.items()}


def rule_json() -> dict:
    """How every capacity of a sweep was read (recorded once in its JSON)."""
    return {"rule": RULE, "fit": "weighted antitonic regression of cell success rates, weights "
            "= flights / design effect; linear between cells (log load in the demand sweep)",
            "interval": f"{LEVEL:g} percentile cluster bootstrap over each cell's airspaces",
            "bootstrap_replicates": BOOTSTRAP_REPLICATES, "bootstrap_seed": BOOTSTRAP_SEED}
