"""Statistics of rates: Wilson score intervals for proportions, Byar's interval for event rates."""

from __future__ import annotations

import math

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
    p = successes / trials
    denom = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == trials else min(1.0, centre + half)
    return lo, hi


def poisson_interval(events: int, exposure: float, z: float = Z95) -> tuple[float, float]:
    """95% interval on an event rate ``events / exposure``; (0, inf) for no exposure.

    Byar's approximation to the exact (Garwood) Poisson interval, close to it from 1 event on.
    """
    if events < 0:
        raise ValueError(f"events must be >= 0, got {events}")
    if exposure <= 0:
        return 0.0, math.inf
    k = events
    lo = 0.0 if k == 0 else k * (1 - 1 / (9 * k) - z / (3 * math.sqrt(k))) ** 3
    k1 = k + 1
    hi = k1 * (1 - 1 / (9 * k1) + z / (3 * math.sqrt(k1))) ** 3
    return lo / exposure, hi / exposure

