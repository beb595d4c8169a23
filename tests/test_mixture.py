"""Training mixtures, the in-loop evaluation and the best policy kept beside the last."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import quiet, read_metrics, small_ddpg

from jaxuam.airspace import stages
from jaxuam.airspace.env import AirspaceEnv, AutoResetEnv
from jaxuam.airspace.stages import Cell, CellGroup, Mixture, Stage, make_stage
from jaxuam.runtime.runio import RunError, load_policy_dir, read_json
from jaxuam.training import mixture
from jaxuam.training.config import TrainConfig
from jaxuam.training.driver import build_groups, policy_net, train
from jaxuam.training.inloop_eval import evaluate_greedy, make_eval_set

FEW = Stage("few", "swarm with 4 UAV slots (a small test group)", limits=(("max_uavs", 4),),
            scenario=(("n_uavs", 2),))
TINY = Stage("tiny", "a test mixture", train_steps=300, mixture=Mixture(
    groups=(
        CellGroup("solo", (Cell("free", 1.0), Cell("ppz", 3.0)), share=0.5),
        CellGroup("many", (Cell("few", 1.0, (("n_uavs", 3),), "swarm_n3"),), share=0.5),
    ),
    eval_stages=("free", "ppz"),
))


def _register(patch) -> str:
    """Register the test stages with ``patch`` (a ``MonkeyPatch``); the mixture's name."""
    patch.setitem(stages.STAGE_REGISTRY, "few", FEW)
    patch.setitem(stages.STAGE_REGISTRY, "tiny", TINY)
    return "tiny"


@pytest.fixture
def tiny(monkeypatch):
    return _register(monkeypatch)


def _config(stage: str, **changes) -> TrainConfig:
    base = TrainConfig(stage="free", reward="dot", n_envs=8, steps=300, chunk_steps=100,
                       learning_starts=500, eval_episodes=16, obs_layout="radar", eval_every=1,
                       eval_during=4, target=None,
                       # every learner switch on: the whole default recipe runs end to end
                       ddpg=small_ddpg().replace(buffer_size=5000, hidden=(16,),
                                                 encoder_features=8, obs_norm=True,
                                                 critic_layernorm=True, twin_critics=True,
                                                 target_noise=0.2, policy_delay=2, n_step=3))
    return base.replace(stage=stage, **changes)


def test_groups_hold_every_cell_and_split_the_airspaces(tiny, monkeypatch):
    groups = build_groups(_config(tiny))
    solo, many = groups
    assert (solo.n_envs, many.n_envs) == (4, 4)
    assert (solo.limits.max_uavs, solo.limits.max_static, solo.limits.max_ppz) == (1, 3, 3)
    # The group holds the larger of its stage's slots (4) and its cells' counts (3).
    assert many.limits.max_uavs == 4 and solo.limits.obs_layout == many.limits.obs_layout == "radar"
    np.testing.assert_array_equal(np.asarray(solo.table.scenario.n_ppz), [0, 3])
    np.testing.assert_array_equal(np.asarray(many.table.scenario.n_uavs), [3])
    assert mixture.cell_names(groups) == ("free", "ppz", "swarm_n3")


def test_the_pilot_mixture_trains_denser_than_the_sweep_and_in_a_larger_airspace():
    groups = {g.group.name: g for g in mixture.build("pilot", "radar", 64)}
    assert sum(g.n_envs for g in groups.values()) == 64
    assert groups["dense_traffic"].limits.max_uavs == 64
    city = groups["city"]
    assert (city.limits.max_uavs, city.limits.area_m) == (100, 15_000.0)
    # Positions are observed relative to the group's own airspace.
    np.testing.assert_array_equal(np.asarray(city.table.sensing.position_scale_m), 15_000.0)
    assert groups["solo"].limits.area_m == 10_000.0


def test_cells_that_differ_in_physics_are_refused(monkeypatch):
    bad = Stage("bad", "cells that differ", train_steps=300,
                mixture=Mixture((CellGroup("g", (Cell("free"), Cell("ppz"))),), ("free",)))
    monkeypatch.setitem(stages.STAGE_REGISTRY, "bad", bad)
    real = mixture.make_stage

    def slower(stage, **kw):
        limits, params = real(stage, **kw)
        if stage == "ppz":
            params = params.replace(physics=params.physics.replace(max_speed_mps=jnp.float32(50)))
        return limits, params

    monkeypatch.setattr(mixture, "make_stage", slower)
    with pytest.raises(ValueError, match="differ in physics"):
        mixture.build("bad", "paper", 4)


def test_rows_are_drawn_by_their_weights():
    rows = np.asarray(mixture.draw_rows(jax.random.PRNGKey(0), (1.0, 3.0), 20_000))
    assert abs(np.mean(rows == 1) - 0.75) < 0.02
    assert not np.any(mixture.draw_rows(jax.random.PRNGKey(0), (1.0,), 5))


def test_a_reset_draws_the_airspace_from_the_reset_params():
    limits, free = make_stage("ppz")
    _, crowded = make_stage("ppz", scenario_overrides={"n_static": 3, "n_ppz": 3})
    free = free.replace(scenario=free.scenario.replace(n_static=jnp.int32(0), n_ppz=jnp.int32(0)))
    env = AutoResetEnv(AirspaceEnv(limits))
    _, state = env.reset(jax.random.PRNGKey(0), free)
    done = state.replace(status=jnp.full_like(state.status, 4))  # every UAV has ended
    _, new, *_ = jax.jit(env.step)(jax.random.PRNGKey(1), done, jnp.zeros((1, 2)), free, crowded)
    assert int(new.time) == 0 and int(jnp.sum(new.ppz_active)) == 3
    assert not np.any(np.asarray(state.ppz_active))


@pytest.fixture(scope="module")
def mixture_run(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    _register(mp)
    out = tmp_path_factory.mktemp("mix")
    config = _config("tiny")
    summary = train(config, out, log=quiet)
    yield config, out, summary
    mp.undo()


def test_mixture_run_evaluates_every_cell_and_keeps_the_best(mixture_run):
    config, out, summary = mixture_run
    rows = read_metrics(out / "metrics.csv")
    assert len(rows) == 3
    for cell in ("free", "ppz", "swarm_n3"):
        assert all(r[f"eval_{cell}"] != "" for r in rows)  # eval_every = 1
    scores = [float(r["eval_score"]) for r in rows]
    cells = [[float(r[f"eval_{c}"]) for c in ("free", "ppz")] for r in rows]
    # the score: mean over groups of the mean over the group's cells
    np.testing.assert_allclose(scores, [(np.mean(c) + float(r["eval_swarm_n3"])) / 2
                                        for c, r in zip(cells, rows, strict=True)], atol=1e-6)
    best = load_policy_dir(out)
    last = load_policy_dir(out / "last")
    assert best.meta["which"] == "best" and last.meta["which"] == "last"
    assert best.net == last.net == policy_net(config)
    lane = summary["lanes"][0]
    np.testing.assert_allclose(lane["in_loop_best_score"], max(scores), atol=1e-6)
    assert set(lane["stages"]) == {"free", "ppz"} and read_json(out / "eval.json")["lanes"]
    # the kept policy flown again on the same evaluation episodes scores what the loop recorded
    evals = make_eval_set(build_groups(config), policy_net(config), config.eval_during,
                          config.seed, 3)
    again = jax.jit(lambda p: evaluate_greedy(evals, p))(best.params)
    np.testing.assert_allclose(float(again["eval_score"]), max(scores), atol=1e-6)


def test_a_run_stops_once_its_in_loop_evaluation_holds_the_target(tmp_path, monkeypatch):
    # The mixture run's own program (the target lives in Python only): with a target of 0 the
    # two evaluations of chunks 1 and 2 both hold it, and the run stops before chunk 3.
    _register(monkeypatch)
    messages = []
    summary = train(_config("tiny", target=0.0), tmp_path, log=messages.append)
    rows = read_metrics(tmp_path / "metrics.csv")
    assert [r["chunk"] for r in rows] == ["1", "2"]
    stopped = read_json(tmp_path / "eval.json")["stopped_early"]
    assert stopped == summary["stopped_early"]
    assert (stopped["after_chunk"], stopped["of_chunks"]) == (2, 3)
    assert "in 2 evaluations in a row (chunks 1, 2" in stopped["reason"]
    assert any(m.startswith("stopped after chunk 2 of 3: the in-loop evaluation") for m in messages)
    assert summary["parallel_steps"] == 200 and load_policy_dir(tmp_path).meta["which"] == "best"
    # resumed, it would train on past its target and overwrite what it wrote: refused unchanged
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    with pytest.raises(RunError, match="is a finished run: the in-loop evaluation reached"):
        train(_config("tiny", target=0.0), tmp_path, resume=True, log=messages.append)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()} == before



def test_a_split_replay_holds_the_same_transitions_with_the_solo_ones_apart(tiny):
    # Before learning starts both runs fly alike: the split replay holds the one buffer's
    # transitions, the single-UAV airspaces' in the solo part.
    from jaxuam.training.loop import make_train

    runs = {}
    for share in (0.0, 0.5):
        base = _config(tiny, learning_starts=5000, eval_every=0)
        config = base.replace(ddpg=base.ddpg.replace(solo_share=share))
        groups = build_groups(config)
        init, chunk = make_train(config, groups)
        tables = tuple(g.table for g in groups)
        ts, _ = jax.jit(chunk)(jax.jit(init)(jax.random.PRNGKey(0), tables), tables)
        runs[share] = ts.buffer
    one, (solo, rest) = runs[0.0], runs[0.5]
    assert int(solo.size) > 0 and int(rest.size) > 0
    assert int(solo.size) + int(rest.size) == int(one.size)
    n = int(one.size)
    kept = np.sort(np.asarray(one.data.reward[:n]))
    split = np.sort(np.concatenate([np.asarray(solo.data.reward[:int(solo.size)]),
                                    np.asarray(rest.data.reward[:int(rest.size)])]))
    np.testing.assert_allclose(kept, split, atol=1e-5)  # two programs: fused differently
    solo_envs = build_groups(config)[0].n_envs  # the solo group: one UAV slot per airspace
    assert int(solo.size) <= config.chunk_steps * solo_envs < int(rest.size)
