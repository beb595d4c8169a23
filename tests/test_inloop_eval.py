"""The in-loop evaluation's episodes per cell, its interval, and the summary that keeps a policy."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import small_ddpg

from jaxuam.agents.ddpg import DDPG
from jaxuam.agents.networks import NetSpec
from jaxuam.airspace.stages import Cell
from jaxuam.evaluation.intervals import share_interval
from jaxuam.layouts import get_layout
from jaxuam.training import loop
from jaxuam.training.inloop_eval import airspaces_per_cell, cell_target, share_lower_bound
from jaxuam.training.mixture import build


def test_the_jitted_lower_bound_is_the_interval_modules():
    rng = np.random.default_rng(3)
    cells = [  # (hits, trials) per airspace: single flights, clustered traffic, all or none arrived
        (rng.integers(0, 2, 40), np.ones(40)),
        (rng.binomial(10, rng.uniform(0.6, 1.0, 12)), np.full(12, 10)),
        (np.full(8, 20), np.full(8, 20)),
        (np.zeros(5), np.full(5, 4)),
        (np.array([3.0]), np.array([4.0])),
    ]
    hits = np.concatenate([h for h, _ in cells]).astype(np.float32)
    trials = np.concatenate([t for _, t in cells]).astype(np.float32)
    seg = np.repeat(np.arange(len(cells)), [len(t) for _, t in cells])
    low = jax.jit(share_lower_bound, static_argnums=3)(jnp.asarray(hits), jnp.asarray(trials),
                                                      jnp.asarray(seg), len(cells))
    want = [share_interval(h, t)[0] for h, t in cells]
    np.testing.assert_allclose(np.asarray(low), want, atol=2e-6)
    assert 0.0 < want[1] < float(np.sum(cells[1][0]) / np.sum(cells[1][1]))


def test_each_cell_flies_the_airspaces_its_flights_need():
    solo, traffic, dense = build("separation", "radar", 64)
    assert list(airspaces_per_cell(solo, 16, 0)) == [16] * 4  # no flights asked: the episodes
    assert list(airspaces_per_cell(solo, 16, 256)) == [256] * 4  # one UAV each
    n_uavs = np.asarray(dense.table.scenario.n_uavs)
    got = airspaces_per_cell(dense, 8, 256)
    assert list(got) == [max(8, -(-256 // n)) for n in n_uavs] and min(got * n_uavs) >= 256
    assert all(airspaces_per_cell(traffic, 16, 256) >= 16)


def test_only_a_registered_stage_has_a_target():
    assert cell_target(Cell("ppz")) == 0.97 and cell_target(Cell("traffic40")) == 0.97
    assert np.isnan(cell_target(Cell("crossing")))  # a stage without a target_success
    assert np.isnan(cell_target(Cell("traffic", 1.0, (("n_uavs", 4),), "traffic_n4")))


@pytest.mark.parametrize("keep_by, kept", [("score", True), ("margin", False)])
def test_a_policy_is_kept_by_the_summary_the_run_names(monkeypatch, keep_by, kept):
    # An evaluation whose mean success beats the kept policy's while its weakest stage does not
    learner = DDPG(small_ddpg(), NetSpec.of(get_layout("radar")))
    agent = learner.init(jax.random.PRNGKey(0))
    old = jax.tree_util.tree_map(jnp.zeros_like, learner.policy_variables(agent))
    ts = loop.TrainState(agent=agent, buffer=None, groups=(), window=None,
                         env_steps=jnp.zeros((), jnp.int32), key=jax.random.PRNGKey(1), best=old,
                         best_score=jnp.float32(0.5 if keep_by == "score" else -0.05),
                         chunks=jnp.zeros((), jnp.int32), anchor=None)
    monkeypatch.setattr(loop, "evaluate_greedy", lambda evals, policy: {
        "eval_score": jnp.float32(0.6), "eval_margin": jnp.float32(-0.1)})
    new, _ = loop._evaluate_and_keep(learner, None, ts, keep_by)
    moved = jax.tree_util.tree_leaves(jax.tree_util.tree_map(
        lambda a, b: bool(jnp.any(a != b)), new.best, old))
    assert any(moved) is kept
    assert float(new.best_score) == pytest.approx(0.6 if keep_by == "score" else -0.05)
