"""Statistics of rates: Wilson score intervals for proportions, Byar's interval for event rates.

The flights of one airspace are not independent (a UAV-UAV collision ends two of them, a hard
airspace fails several), so the unit of evidence is the airspace (episode). ``share_interval``
and ``rate_interval`` take per-airspace counts and widen Wilson's and Byar's intervals by the
*design effect*: the cluster-robust (between-airspace) variance of the pooled ratio estimator
over the variance the same estimate would have were every flight independent (Kish's effective
sample size, Korn and Graubard's interval for survey proportions). Why this and not a cluster
bootstrap: it is deterministic (no resampling, so identical on every run and device count), it
keeps Wilson's good behaviour near 0 and 1 where a percentile bootstrap collapses to a point
(every flight arriving), and with one flight per airspace it is Wilson's interval exactly
(``docs/design.md``, "Intervals by airspace").
"""

from __future__ import annotations

import math

import numpy as np

Z95 = 1.959963984540054
"""Two-sided 95% normal quantile."""


def wilson_interval(successes: int, trials: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (95% by default); (0, 1) for no trials.

    The lower bound is exactly 0.0 for no successes and the upper bound exactly 1.0 for all
    successes (in exact arithmetic they are; in floating point ``centre - half`` leaves ~1e-17).
    """
    if trials <= 0:
        return 0.0, 1.0
    if not 0 <= successes <= trials:
        raise ValueError(f"successes must be in [0, trials={trials}], got {successes}")
    return wilson_bounds(successes / trials, trials, z)


def poisson_interval(events: float, exposure: float, z: float = Z95) -> tuple[float, float]:
    """95% interval on an event rate ``events / exposure``; (0, inf) for no exposure.

    Byar's approximation to the exact (Garwood) Poisson interval, close to it from 1 event on.
    """
    if events < 0:
        raise ValueError(f"events must be >= 0, got {events}")
    if exposure <= 0:
        return 0.0, math.inf
    k = events  # an effective (design-effect scaled) count may be fractional
    lo = 0.0 if k == 0 else max(0.0, k * (1 - 1 / (9 * k) - z / (3 * math.sqrt(k))) ** 3)
    k1 = k + 1
    hi = k1 * (1 - 1 / (9 * k1) + z / (3 * math.sqrt(k1))) ** 3
    return lo / exposure, hi / exposure



INTERVAL_METHOD = ("cluster-robust: Wilson (shares) and Byar (rates per exposure) on the "
                   "effective count, design effect from the between-airspace variance")
"""How every interval of a tally is made (recorded in ``sweep.json``)."""


def design_effect(hits: np.ndarray, trials: np.ndarray, unit_var: float) -> float:
    """Between-airspace variance of ``sum(hits) / sum(trials)`` over ``unit_var``, at least 1.

    ``hits`` and ``trials`` (K,) per airspace; ``unit_var``: the estimate's variance were every
    trial independent (the same small-sample correction, so that one trial per airspace gives
    exactly 1). The cluster-robust variance is ``K / (K - 1) sum((h_k - p t_k)^2) / T^2``. It is
    floored at 1 (no credit for airspaces whose flights look more alike than chance: the
    effective count never exceeds the flights, as Korn and Graubard truncate it), and is 1 with
    fewer than two airspaces or no variation to measure (``unit_var`` 0: every flight ended alike).
    """
    hits = np.asarray(hits, np.float64)
    trials = np.asarray(trials, np.float64)
    k, total = int(np.count_nonzero(trials)), float(trials.sum())
    if k < 2 or unit_var <= 0.0 or total <= 0.0:
        return 1.0
    p = float(hits.sum()) / total
    resid = hits - p * trials
    cluster_var = k / (k - 1) * float(np.sum(resid * resid)) / (total * total)
    return max(1.0, round(cluster_var / unit_var, 9))  # rounding: exactly 1 where they agree


def wilson_bounds(p: float, n: float, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a share ``p`` observed over ``n`` (possibly effective) trials."""
    if n <= 0:
        return 0.0, 1.0
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if p <= 0.0 else max(0.0, centre - half)
    hi = 1.0 if p >= 1.0 else min(1.0, centre + half)
    return lo, hi


def share_interval(hits: np.ndarray, trials: np.ndarray,
                   z: float = Z95) -> tuple[float, float, float]:
    """95% interval of the pooled share ``sum(hits) / sum(trials)`` over airspaces.

    ``hits``, ``trials`` (K,): per airspace. Returns ``(lo, hi, design effect)``: Wilson's
    interval on ``sum(trials) / deff`` effective trials (``design_effect``). Airspaces whose
    flights all end alike give about the width of K trials; independent flights about
    Wilson's over all of them; one flight per airspace exactly Wilson's.
    """
    hits = np.asarray(hits, np.float64)
    trials = np.asarray(trials, np.float64)
    total = float(trials.sum())
    if total <= 0:
        return 0.0, 1.0, 1.0
    h = float(hits.sum())
    if not 0 <= h <= total:
        raise ValueError(f"hits must be in [0, trials={total:g}], got {h:g}")
    p = h / total
    unit_var = p * (1.0 - p) / (total - 1.0) if total > 1 else 0.0
    deff = design_effect(hits, trials, unit_var)
    lo, hi = wilson_bounds(p, total / deff, z)
    return lo, hi, deff


def rate_interval(events: np.ndarray, exposure: np.ndarray,
                  z: float = Z95) -> tuple[float, float, float]:
    """95% interval of the pooled rate ``sum(events) / sum(exposure)`` over airspaces.

    ``events``, ``exposure`` (K,): per airspace. Returns ``(lo, hi, design effect)``: Byar's
    interval (``poisson_interval``) on ``sum(events) / deff`` events over ``sum(exposure) /
    deff``, the design effect against a Poisson count's variance ``rate / exposure``.
    """
    events = np.asarray(events, np.float64)
    exposure = np.asarray(exposure, np.float64)
    total, count = float(exposure.sum()), float(events.sum())
    if count < 0:
        raise ValueError(f"events must be >= 0, got {count:g}")
    if total <= 0:
        return 0.0, math.inf, 1.0
    deff = design_effect(events, exposure, count / (total * total))
    lo, hi = poisson_interval(count / deff, total / deff, z)
    return lo, hi, deff
