"""The training-curve benchmark: minutes summed from each chunk's rate, the evaluations it reads."""

from __future__ import annotations

import csv

import pytest
from conftest import benchmark_module

FIELDS = ["chunk", "parallel_steps", "env_steps", "steps_per_s", "eval_score", "eval_ppz"]


def _curve_module():
    return benchmark_module("training_curve")


def _run(folder, rows):
    folder.mkdir()
    with open(folder / "metrics.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)
    return folder


def test_minutes_sum_each_chunks_steps_over_its_rate_and_only_evaluated_chunks_are_points(tmp_path):
    # 4 airspaces; chunk 1 at 40 env steps/s (compilation), chunk 2 at 400: 60 s + 6 s.
    run = _run(tmp_path / "a", [
        {"chunk": 1, "parallel_steps": 600, "env_steps": 2400, "steps_per_s": 40,
         "eval_score": "", "eval_ppz": ""},
        {"chunk": 2, "parallel_steps": 1200, "env_steps": 4800, "steps_per_s": 400,
         "eval_score": 0.5, "eval_ppz": 0.25}])
    rows = _curve_module().curve(run)
    assert len(rows) == 1
    assert rows[0]["train_min"] == pytest.approx(66.0 / 60.0)
    assert rows[0]["parallel_steps"] == 1200 and rows[0]["ppz"] == 0.25


def test_the_figure_draws_against_steps_and_an_unknown_axis_is_refused(tmp_path, capsys):
    module = _curve_module()
    run = _run(tmp_path / "a", [{"chunk": 1, "parallel_steps": 250, "env_steps": 1000,
                                 "steps_per_s": 100, "eval_score": 0.75, "eval_ppz": 1.0}])
    out = tmp_path / "curve.png"
    assert module.main([str(run), "--stages", "score,ppz", "--x", "steps", "--out", str(out)]) == 0
    assert out.stat().st_size > 0
    assert "| 0.2 | 250 | 0.750 | 1.000 |" in capsys.readouterr().out
    with pytest.raises(SystemExit) as bad:
        module.main([str(run), "--x", "hours"])
    assert bad.value.code == 2
    with pytest.raises(SystemExit) as missing:
        module.main([str(tmp_path / "no-run")])
    assert missing.value.code == 2 and "no metrics.csv" in capsys.readouterr().err


def test_chained_runs_count_on_from_the_end_of_the_part_before():
    first = [{"train_min": 1.0, "parallel_steps": 500, "ppz": 0.5},
             {"train_min": 2.0, "parallel_steps": 1000, "ppz": 0.6}]
    second = [{"train_min": 0.5, "parallel_steps": 250, "ppz": 0.7}]
    rows = _curve_module().chained([first, [], second])
    assert [(r["train_min"], r["parallel_steps"], r["ppz"]) for r in rows] == [
        (1.0, 500, 0.5), (2.0, 1000, 0.6), (2.5, 1250, 0.7)]
