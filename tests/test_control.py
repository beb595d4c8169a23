"""Controllers: the registry, the protocol (memory included), and what each baseline can do."""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import make_state

from jaxuam.airspace.env import AirspaceEnv
from jaxuam.airspace.stages import make_stage
from jaxuam.airspace.state import ARRIVED, COLLIDED
from jaxuam.config import EnvLimits
from jaxuam.control import REGISTRY, Stateless, controller_names, make_controller
from jaxuam.control.base import bind_limits
from jaxuam.evaluation.rollout import make_rollout

BASELINES = tuple(n for n in controller_names() if not REGISTRY[n].needs_policy)
"""Every registered controller that needs no trained policy (a new baseline is tested here)."""


def test_registry_lists_every_controller_once_in_rank_order():
    names = controller_names()
    assert names[:4] == ("ddpg", "straight", "apf", "mvp")
    assert len(set(names)) == len(names)
    for name in names:
        entry = REGISTRY[name]
        assert entry.description and entry.colour
    with pytest.raises(ValueError, match="unknown controller 'autopilot'"):
        make_controller("autopilot")
    with pytest.raises(ValueError, match="needs a trained policy"):
        make_controller("ddpg")


@pytest.mark.parametrize("name", BASELINES)
def test_baseline_actions_in_limits(name):
    limits, params = make_stage("traffic")
    controller, weights = make_controller(name)
    controller = bind_limits(controller, limits)  # the planner needs the airspace's size
    env = AirspaceEnv(limits)
    keys = jax.random.split(jax.random.PRNGKey(3), 32)
    obs, state = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
    # Random velocities, including the speed limit: actions stay finite and in [-1, 1].
    vel = jax.random.uniform(jax.random.PRNGKey(4), state.vel.shape, minval=-50.0, maxval=50.0)
    state = state.replace(vel=vel)

    def act(s, o):
        return controller.act(weights, controller.init(s, params), s, o, params)[0]

    action = np.asarray(jax.jit(jax.vmap(act))(state, obs))
    assert action.shape == (32, limits.max_uavs, 2)
    assert np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1.0)


@dataclass(frozen=True)
class CountingPilot:
    """Flies straight and counts its steps in its memory: the protocol carries memory."""

    name: str = "counting"
    obs_layout: str | None = None

    def init(self, state, params):
        return jnp.zeros((), jnp.int32)

    def act(self, weights, memory, state, obs, params):
        straight, _ = make_controller("straight")
        action, _ = straight.act(None, (), state, obs, params)
        return action, memory + 1


def test_a_controller_keeps_memory_between_steps():
    limits, params = make_stage("free")
    keys = jax.random.split(jax.random.PRNGKey(0), 8)
    flown = make_rollout(limits, CountingPilot())(keys, params)
    # Every airspace stepped as long as the loop ran: its counter is the loop's step count.
    assert np.all(np.asarray(flown.memory) == int(flown.steps))
    assert int(flown.steps) > 50
    same = make_rollout(limits, make_controller("straight")[0])(keys, params)
    np.testing.assert_array_equal(np.asarray(flown.state.status), np.asarray(same.state.status))


def _fly(limits, state, name):
    _, params = make_stage("free", limits_overrides={"max_uavs": 2, "max_static": 1,
                                                     "max_dynamic": 1, "max_ppz": 1},
                           scenario_overrides={"n_uavs": 2})
    controller, weights = make_controller(name)
    controller = bind_limits(controller, limits)
    env = AirspaceEnv(limits)
    step = jax.jit(env.step)
    act = jax.jit(lambda m, s, o: controller.act(weights, m, s, o, params))
    obs = env.observe(state, params)
    memory = controller.init(state, params)
    for _ in range(400):
        action, memory = act(memory, state, obs)
        obs, state, *_ = step(None, state, action, params)
        if not bool(jnp.any(state.flying)):
            break
    return np.asarray(state.status)


def test_mvp_resolves_a_head_on_conflict_that_straight_does_not():
    limits = EnvLimits(max_uavs=2, max_static=1, max_dynamic=1, max_ppz=1)
    state = make_state(
        [{"pos": (2000.0, 5000.0), "dest": (8000.0, 5000.0)},
         {"pos": (8000.0, 5000.0), "dest": (2000.0, 5000.0)}], limits=limits)
    assert np.all(_fly(limits, state, "straight") == COLLIDED)
    assert np.all(_fly(limits, state, "mvp") == ARRIVED)
    assert np.all(_fly(limits, state, "planner") == ARRIVED)


def test_apf_and_mvp_go_around_an_obstacle_on_the_line():
    limits = EnvLimits(max_uavs=2, max_static=1, max_dynamic=1, max_ppz=1)
    state = make_state([{"pos": (2000.0, 5000.0), "dest": (8000.0, 5000.0)}],
                       static=[(5000.0, 5020.0)], limits=limits)
    assert _fly(limits, state, "straight")[0] == COLLIDED
    assert _fly(limits, state, "apf")[0] == ARRIVED
    assert _fly(limits, state, "mvp")[0] == ARRIVED
    assert _fly(limits, state, "planner")[0] == ARRIVED


def test_avoidance_baselines_beat_straight_on_traffic():
    limits, params = make_stage("traffic")
    keys = jax.random.split(jax.random.PRNGKey(7), 40)
    success = {}
    for name in ("straight", "apf", "mvp", "planner"):
        controller, weights = make_controller(name)
        status = np.asarray(make_rollout(limits, controller)(keys, params, weights).state.status)
        success[name] = float(np.mean(status == ARRIVED))
    assert success["mvp"] > success["straight"] + 0.2
    assert success["apf"] > success["straight"] + 0.1
    assert success["planner"] > success["straight"] + 0.2


def test_stateless_wraps_a_function():
    controller = Stateless("zero", lambda state, obs, params, limits: jnp.zeros_like(state.pos))
    assert controller.init(None, None) == ()
    state = make_state([{"pos": (2000.0, 5000.0), "dest": (8000.0, 5000.0)}], limits=EnvLimits())
    action, memory = controller.act(None, (), state, None, None)
    assert memory == () and np.all(np.asarray(action) == 0.0)
