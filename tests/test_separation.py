"""Conflicts, losses of separation and their severity, counted once per pair-event."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from jaxuam.config import CONFLICT_LOOKAHEAD_S, LOS_SEPARATION_M, Physics
from jaxuam.evaluation.separation import empty_pairs, pair_step, total_severity
from jaxuam.evaluation.tally import min_flight_time_s

FAR_M = 5000.0


def _step(log, gap_m, closing_mps=0.0, flying=(True, True, True)):
    """Two UAVs ``gap_m`` apart on the x axis closing at ``closing_mps``; a third far away."""
    pos = jnp.array([[0.0, 0.0], [gap_m, 0.0], [FAR_M, FAR_M]])
    vel = jnp.array([[closing_mps / 2, 0.0], [-closing_mps / 2, 0.0], [0.0, 0.0]])
    return pair_step(log, pos, vel, jnp.array(flying))


def test_los_and_conflict_counted_once_per_pair_event():
    log = empty_pairs(3)
    for gap in (1000.0, 100.0, 100.0, 100.0, 1000.0, 100.0):
        log = _step(log, gap)
    assert int(log.los_events) == 2  # entered twice; staying inside counts once
    assert int(log.conflicts) == 2  # a LoS is a conflict too


def test_conflict_is_predicted_before_the_loss():
    # Head-on at 2 x 70 m/s, 2 km apart: the closest approach (0 m) is 14 s ahead.
    log = _step(empty_pairs(3), 2000.0, closing_mps=140.0)
    assert int(log.conflicts) == 1 and int(log.los_events) == 0
    # Beyond the look-ahead: no conflict yet.
    far = (CONFLICT_LOOKAHEAD_S + 5.0) * 140.0
    assert int(_step(empty_pairs(3), far, closing_mps=140.0).conflicts) == 0
    # Moving apart: no conflict.
    assert int(_step(empty_pairs(3), 300.0, closing_mps=-140.0).conflicts) == 0


def test_severity_is_the_deepest_intrusion_of_each_event():
    log = empty_pairs(3)
    for gap in (140.0, 75.0, 120.0, 1000.0, 135.0):  # event 1 reaches 75 m, event 2 135 m
        log = _step(log, gap)
    assert int(log.los_events) == 2
    expected = 0.5 + (1 - 135.0 / LOS_SEPARATION_M)
    assert float(total_severity(log)) == pytest.approx(expected, abs=1e-5)
    assert float(log.severity_max) == pytest.approx(0.5, abs=1e-5)


def test_a_uav_that_has_ended_neither_conflicts_nor_loses_separation():
    log = _step(empty_pairs(3), 50.0, flying=(True, False, True))
    assert int(log.conflicts) == 0 and int(log.los_events) == 0


def test_min_flight_time_from_rest():
    ph = Physics()
    a, v = float(ph.max_accel_mps2), float(ph.max_speed_mps)
    short = 100.0 + 0.5 * a * 10.0**2  # 10 s of acceleration, below the speed limit
    long = 100.0 + v * v / (2 * a) + 700.0  # the ramp, then 10 s at 70 m/s
    t = min_flight_time_s(np.array([[short, 0.0], [long, 0.0]]), ph)
    np.testing.assert_allclose(t, [10.0, v / a + 10.0], rtol=1e-9)
    # Along the diagonal the per-axis limit gives sqrt(2) times the acceleration.
    diag = min_flight_time_s(np.array([[short, short]]) / np.sqrt(2), ph)
    assert diag[0] < 10.0
