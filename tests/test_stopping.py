"""When a training run stops early: a success target held, or the time limit."""

from __future__ import annotations

import pytest

from jaxuam.training.stopping import TARGET_HOLD_EVALS, StopRule, target_reached


def _rows(scores_by_chunk: list[list[float | str]]) -> list[dict]:
    """metrics.csv rows: one per chunk and lane; "" for a chunk without an evaluation."""
    return [{"chunk": c + 1, "lane": lane, "eval_score": s}
            for c, scores in enumerate(scores_by_chunk) for lane, s in enumerate(scores)]


def test_the_target_must_hold_in_every_lane_for_evaluations_in_a_row():
    assert TARGET_HOLD_EVALS == 2
    assert target_reached(_rows([[1.0, 1.0]]), 0.99) is None  # one evaluation is not enough
    assert target_reached(_rows([[1.0, 1.0], ["", ""], [0.995, 1.0]]), 0.99) is not None
    assert target_reached(_rows([[1.0, 1.0], [1.0, 0.98]]), 0.99) is None  # lane 1 falls short
    assert target_reached(_rows([[0.9, 0.9], [1.0, 1.0], [1.0, 1.0]]), 0.99) is not None
    assert target_reached(_rows([[1.0, 1.0], [1.0, 1.0], [0.5, 1.0]]), 0.99) is None  # the last
    reason = target_reached(_rows([[0.99], [1.0]]), 0.99)
    assert reason == ("the in-loop evaluation reached the target success 99.0% in 2 evaluations "
                      "in a row (chunks 1, 2; lowest 99.0%)")
    assert target_reached(_rows([["", ""], ["", ""]]), 0.0) is None  # no evaluation, no stop


def test_a_stop_rule_without_target_or_limit_never_stops():
    assert StopRule().check(_rows([[1.0], [1.0], [1.0]])) is None


def test_the_time_limit_stops_after_it_passed(monkeypatch):
    clock = iter([150.0, 200.0])
    monkeypatch.setattr("jaxuam.training.stopping.time.perf_counter", lambda: next(clock))
    rule = StopRule(max_train_s=60.0, started=100.0)
    assert rule.check([]) is None  # 50 s in
    assert rule.check([]) == "--max-minutes: 1 min of training had passed"


@pytest.mark.parametrize("target", [0.0, 1.0])
def test_the_target_bounds_are_inclusive(target):
    assert target_reached(_rows([[target], [target]]), target) is not None
