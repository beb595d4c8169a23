"""The flight plan as observation values: the route layout, the ddpg controller that files the
plan, and the trainer that writes its teacher's routes into what the policy reads."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from conftest import small_ddpg

from jaxuam.agents.networks import PolicyNet
from jaxuam.airspace.env import AirspaceEnv
from jaxuam.airspace.plan import ROUTE_LAYOUT, with_plan
from jaxuam.airspace.stages import make_stage
from jaxuam.control.planner import Planner
from jaxuam.control.policy import PolicyController
from jaxuam.evaluation.rollout import reset_airspaces
from jaxuam.layouts import get_layout
from jaxuam.training.config import TrainConfig
from jaxuam.training.loop import make_train
from jaxuam.training.mixture import single_group

SCALE_M = 10_000.0
PLAN = ROUTE_LAYOUT.slices["wp1"].start  # first plan column


def test_the_route_layout_is_the_radar_and_two_waypoints():
    radar = get_layout("radar")
    assert ROUTE_LAYOUT.size == radar.size + 4 and ROUTE_LAYOUT.needs_plan
    assert ROUTE_LAYOUT.names[:radar.size] == radar.names
    assert ROUTE_LAYOUT.names[radar.size:] == ("wp1_x", "wp1_y", "wp2_x", "wp2_y")
    assert not radar.needs_plan


def test_the_environment_reads_the_direct_route():
    limits, params = make_stage("ppz", limits_overrides={"obs_layout": "route"})
    obs, state = jax.jit(AirspaceEnv(limits).reset)(jax.random.PRNGKey(0), params)
    radar_limits = dataclasses.replace(limits, obs_layout="radar")
    radar_obs = jax.jit(AirspaceEnv(radar_limits).observe)(state, params)
    obs, radar_obs = np.asarray(obs), np.asarray(radar_obs)
    np.testing.assert_array_equal(obs[:, :PLAN], radar_obs)
    dist = obs[:, 0]  # destination distance / scale: the direct route's waypoint dead ahead
    np.testing.assert_allclose(obs[:, PLAN:], np.stack([dist, 0 * dist] * 2, -1), atol=1e-6)


def _route() -> tuple[jax.Array, jax.Array]:
    """One UAV's plan: (1000, 0), then the goal (1000, 1000) repeated; the next waypoint first."""
    w = np.tile(np.array([1000.0, 1000.0], np.float32), (6, 1))
    w[0] = (1000.0, 0.0)
    return jnp.asarray(w)[None], jnp.zeros((1,), jnp.int32)


def test_with_plan_writes_the_next_two_waypoints_in_the_destination_frame():
    obs = jnp.full((1, ROUTE_LAYOUT.size), 0.5)
    pos, dest = jnp.zeros((1, 2)), jnp.array([[1000.0, 1000.0]])
    waypoints, nxt = _route()
    out = np.asarray(with_plan(ROUTE_LAYOUT, obs, pos, dest, waypoints, nxt, SCALE_M,
                               jnp.array([True])))
    h = 1000.0 / math.sqrt(2.0)  # the destination frame is the world turned by 45 degrees
    np.testing.assert_allclose(out[0, PLAN:], np.array([h, -h, 2 * h, 0.0]) / SCALE_M, atol=1e-6)
    np.testing.assert_array_equal(out[0, :PLAN], 0.5)  # the radar's values are untouched
    # On the last leg both waypoints are the goal.
    last = np.asarray(with_plan(ROUTE_LAYOUT, obs, pos, dest, waypoints, jnp.array([1]), SCALE_M,
                                jnp.array([True])))
    np.testing.assert_allclose(last[0, PLAN:], np.array([2 * h, 0, 2 * h, 0]) / SCALE_M,
                               atol=1e-6)
    kept = with_plan(ROUTE_LAYOUT, obs, pos, dest, waypoints, nxt, SCALE_M, jnp.array([False]))
    np.testing.assert_array_equal(np.asarray(kept), np.asarray(obs))
    radar = jnp.full((1, get_layout("radar").size), 0.5)
    assert with_plan(get_layout("radar"), radar, pos, dest, waypoints, nxt, SCALE_M,
                     jnp.array([True])) is radar


def test_a_route_policy_files_the_planners_plan_and_reads_it():
    limits, params = make_stage("ppz", limits_overrides={"obs_layout": "route"})
    keys = jax.random.split(jax.random.PRNGKey(5), 16)
    states = reset_airspaces(limits, keys, params)
    controller = PolicyController(PolicyNet((8,), "route", 8), limits=limits)
    env = AirspaceEnv(limits)

    def one(state):
        memory = controller.init(state, params)
        obs, memory = controller.observe(memory, state, env.observe(state, params), params)
        return memory, obs, Planner(limits=limits).init(state, params)

    memory, obs, planned = jax.jit(jax.vmap(one))(states)
    np.testing.assert_array_equal(np.asarray(memory[0]), np.asarray(planned[0]))
    w, pos, dest = np.asarray(memory[0])[:, 0], np.asarray(states.pos)[:, 0], np.asarray(
        states.dest)[:, 0]
    to_wp1 = np.linalg.norm(w[:, 0] - pos, axis=-1) / SCALE_M
    np.testing.assert_allclose(np.linalg.norm(np.asarray(obs)[:, 0, PLAN:PLAN + 2], axis=-1),
                               to_wp1, rtol=1e-5)
    detour = np.linalg.norm(w[:, 0] - dest, axis=-1) > 1.0
    assert detour.any()  # some ppz flights must go round a zone: the plan shows it
    assert (np.abs(np.asarray(obs)[detour, 0, PLAN + 1]) > 1e-3).all()  # off the direct line
    radar = PolicyController(PolicyNet((8,), "radar", 8), limits=limits)
    assert radar.init(jax.tree_util.tree_map(lambda x: x[0], states), params) == ()


def test_a_route_lane_trains_on_observations_that_carry_the_plan():
    """A 100-step chunk on ``ppz`` in the route layout (no teaching, Eq. 7): every stored
    observation's plan is the teacher's route, and a transition's next observation is the one
    the policy reads at the next step (the same plan, moved on)."""
    cfg = dataclasses.replace(TrainConfig(), stage="ppz", reward="dot", n_envs=4,
                              chunk_steps=100, learning_starts=10**6, obs_layout="route",
                              ddpg=small_ddpg(), target=None, eval_every=0)
    limits, params = make_stage("ppz", limits_overrides={"obs_layout": "route"})
    group = single_group(limits, params, cfg.n_envs)
    init, chunk = make_train(cfg, (group,))
    ts = jax.jit(init)(jax.random.PRNGKey(0), (group.table,))
    ts, _ = jax.jit(chunk)(ts, (group.table,))
    n = int(ts.buffer.size)
    assert n == 4 * 100  # one UAV flying in each airspace at every step
    obs, nxt_obs = np.asarray(ts.buffer.data.obs[:n]), np.asarray(ts.buffer.data.next_obs[:n])
    alive = np.asarray(ts.buffer.data.discount[:n]) > 0
    assert (np.abs(obs[:, PLAN + 1]) > 1e-3).mean() > 0.1  # detours are seen
    # Row 4 t + e is airspace e at step t: its next observation is what it reads at t + 1.
    following = np.concatenate([obs[4:], np.zeros((4, obs.shape[1]))])
    ok = alive & (np.arange(n) < n - 4)
    np.testing.assert_allclose(nxt_obs[ok], following[ok], atol=1e-5)
