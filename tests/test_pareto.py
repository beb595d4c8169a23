"""The Pareto benchmark's statistics: the paired difference by airspace and the verdicts."""

from __future__ import annotations

import numpy as np
from conftest import benchmark_module

from jaxuam.evaluation.intervals import Z95


def test_the_paired_difference_is_by_airspace_and_zero_width_where_both_fly_alike():
    pareto = benchmark_module("pareto")
    flights = np.full(4, 10.0)
    same = np.array([9.0, 10.0, 8.0, 10.0])
    assert pareto.paired_difference(same, same, flights) == (0.0, 0.0, 0.0)
    new = same + np.array([1.0, 0.0, 2.0, 0.0])  # 3 more arrivals of 40 flights
    d, lo, hi = pareto.paired_difference(new, same, flights)
    diff = new - same
    se = np.sqrt(4 / 3 * np.sum((diff - d * flights) ** 2)) / 40
    assert d == 3 / 40 and np.isclose(hi - d, Z95 * se) and np.isclose(d - lo, Z95 * se)


def test_traffic_must_be_surely_better_and_one_uav_not_surely_worse():
    pareto = benchmark_module("pareto")
    assert pareto.verdict("traffic40", 0.001, 0.02) == "better"
    assert pareto.verdict("traffic", -0.001, 0.02) == "not better"
    assert pareto.verdict("ppz", -0.03, 0.0) == "at least"
    assert pareto.verdict("dense", -0.05, -0.001) == "worse"
