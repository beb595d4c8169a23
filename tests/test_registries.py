"""The registries: stages, observation layouts and the table of tally metrics, each defined once."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from jaxuam import layouts
from jaxuam.airspace import stages
from jaxuam.airspace.stages import Stage, get_stage, make_stage, register_stage, stage_names
from jaxuam.evaluation.tally import FIGURE_METRICS, METRICS, OUTCOMES, in_table_order, tally
from jaxuam.training.config import TrainConfig


@pytest.fixture
def registry(monkeypatch):
    """The stage registry, restored after the test."""
    monkeypatch.setattr(stages, "STAGE_REGISTRY", dict(stages.STAGE_REGISTRY))
    return stages.STAGE_REGISTRY


def test_a_stage_is_one_registration(registry):
    register_stage(Stage("corridor", "two PPZs and a wall of obstacles",
                         limits=(("max_static", 5), ("max_ppz", 2)),
                         scenario=(("n_static", 5), ("n_ppz", 2)), train_steps=1234))
    limits, params = make_stage("corridor")
    assert (limits.max_static, int(params.scenario.n_ppz)) == (5, 2)
    assert "corridor" in stage_names(trainable=True)
    assert TrainConfig.for_stage("corridor").steps == 1234
    assert get_stage("corridor").as_mixture().eval_stages == ("corridor",)


def test_stage_lookups_refuse_what_is_not_there(registry):
    with pytest.raises(ValueError, match="unknown stage 'nowhere'; choose one of free, ppz"):
        make_stage("nowhere")
    with pytest.raises(ValueError, match="'generalist' is a mixture of stages"):
        make_stage("generalist")
    with pytest.raises(ValueError, match="for evaluation only"):
        TrainConfig.for_stage("crossing")  # no training budget: never a silent 1-step run
    with pytest.raises(ValueError, match="already registered"):
        register_stage(Stage("free", "another free stage"))
    with pytest.raises(ValueError, match="train_steps must be an int >= 1"):
        register_stage(Stage("broken", "no budget", train_steps=0))


def test_the_builtin_stages():
    assert stages.STAGES == ("free", "ppz", "dense", "crossing", "swarm", "traffic", "traffic40")
    assert stage_names(trainable=True) == ("free", "ppz", "dense", "swarm", "traffic", "traffic40",
                                           "generalist", "pilot", "separation")
    assert stage_names(mixture=True) == ("generalist", "pilot", "separation")
    mix = get_stage("generalist").mixture
    assert all(c.stage in stages.STAGES for g in mix.groups for c in g.cells)


def test_a_layout_is_one_registration(monkeypatch):
    monkeypatch.setattr(layouts, "OBS_LAYOUTS", dict(layouts.OBS_LAYOUTS))
    paper = layouts.get_layout("paper")
    small = layouts.register_layout(dataclasses.replace(paper, name="paper6",
                                                        fields=paper.fields[:3]))
    assert layouts.get_layout("paper6") is small and small.size == 6
    with pytest.raises(ValueError, match="already registered"):
        layouts.register_layout(dataclasses.replace(paper, name="paper6"))
    with pytest.raises(ValueError, match="unknown obs_layout 'lidar'; choose one of"):
        layouts.get_layout("lidar")


def _one_airspace() -> dict:
    status = np.array([[1, 2, 5, 6]])  # arrived, collided, timed out, absent
    zeros = np.zeros((1, 4))
    return {"status": status, "collided_uav": np.array([[0, 1, 0, 0]], bool),
            "collided_obstacle": zeros.astype(bool), "flight_steps": np.array([[60, 20, 800, 0]]),
            "flown_m": np.array([[4200.0, 900.0, 3000.0, 0.0]]), "origin": np.zeros((1, 4, 2)),
            "dest": np.array([[[4000.0, 0.0]] * 4]), "conflicts": np.array([2]),
            "los_events": np.array([1]), "los_severity_sum": np.array([0.5]),
            "los_severity_max": np.array([0.5])}


def test_every_tally_number_is_in_the_table_and_in_its_order():
    from jaxuam.config import Physics

    row = tally(_one_airspace(), Physics())
    keys = [m.key for m in METRICS]
    table_keys = [k for k in row if not k.endswith("_ci95")]
    assert table_keys == [k for k in keys if k in row]
    assert set(keys) - set(row) == {"dep", "mean_return"}  # added per sweep cell; no returns given
    assert row["success"]["count"] == 1 and row["collision_uav"]["count"] == 1
    assert row["timeout"]["count"] == 1 and row["uav_flights"] == 3
    assert OUTCOMES == ("arrived", "collided", "entered_ppz", "exited", "timed_out")
    with pytest.raises(KeyError, match="not in METRICS"):
        in_table_order({**row, "new_metric": 1.0})


def test_figures_are_the_table_rows_with_a_figure():
    from jaxuam.plots import DENSITY_METRICS, METRIC_FIGURES

    assert [k for k, _, _ in DENSITY_METRICS] == [m.key for m in FIGURE_METRICS]
    assert METRIC_FIGURES[0] == "density_success.png" and len(METRIC_FIGURES) == 9
