"""The gymnasium adapter: API conformance, seeding, bounds, a solvable episode, refusals."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from jaxuam.gym_env import EVENT_KEYS, JaxUamEnv  # noqa: E402

MAX_SPEED = 70.0
MAX_ACCEL = 0.3 * 9.80665
SCALE_M = 10_000.0


@pytest.fixture(scope="module")
def free_env() -> JaxUamEnv:
    return JaxUamEnv("free")


@pytest.mark.parametrize("stage", ["free", "dense"])
def test_check_env_passes_without_warnings(stage):
    # Every warning check_env emits is turned into an error: none is expected, so none is
    # filtered. (check_env without a spec skips the seeded-determinism asserts; the tests below
    # cover determinism directly.)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(JaxUamEnv(stage), skip_render_check=True)


def test_spaces(free_env):
    obs_space, act_space = free_env.observation_space, free_env.action_space
    assert obs_space.shape == (8,) and obs_space.dtype == np.float32
    assert act_space.shape == (2,) and act_space.dtype == np.float32
    np.testing.assert_array_equal(act_space.low, -1.0)
    np.testing.assert_array_equal(act_space.high, 1.0)
    np.testing.assert_array_equal(obs_space.high[2:], 1.0)
    np.testing.assert_array_equal(obs_space.low, -obs_space.high)
    d_max = math.sqrt(2.0) * (10_000.0 + 70.0) / SCALE_M
    np.testing.assert_allclose(obs_space.high[:2], d_max, rtol=1e-6)
    assert np.all(np.isfinite(obs_space.high))


def _rollout(env: JaxUamEnv, seed: int, actions: np.ndarray):
    obs, _ = env.reset(seed=seed)
    traj = [obs]
    rewards = []
    for a in actions:
        obs, r, term, trunc, _ = env.step(a)
        traj.append(obs)
        rewards.append(r)
        if term or trunc:
            break
    return np.stack(traj), np.array(rewards)


def test_same_seed_same_episode(free_env):
    actions = np.random.default_rng(0).uniform(-1, 1, (30, 2)).astype(np.float32)
    traj_a, rew_a = _rollout(free_env, 7, actions)
    other = JaxUamEnv("free")
    traj_b, rew_b = _rollout(other, 7, actions)
    np.testing.assert_array_equal(traj_a, traj_b)
    np.testing.assert_array_equal(rew_a, rew_b)
    traj_c, _ = _rollout(free_env, 8, actions)
    assert not np.array_equal(traj_a[0], traj_c[0])


def test_unseeded_resets_continue_the_seeded_stream(free_env):
    first = [free_env.reset(seed=3)[0]] + [free_env.reset()[0] for _ in range(2)]
    again = [free_env.reset(seed=3)[0]] + [free_env.reset()[0] for _ in range(2)]
    np.testing.assert_array_equal(np.stack(first), np.stack(again))
    assert not np.array_equal(first[1], first[2])


def _fly_to_destination(obs: np.ndarray) -> np.ndarray:
    """The straight controller from the observation alone: track the fastest stoppable velocity."""
    to_dest = obs[0:2].astype(np.float64) * SCALE_M
    dist = float(np.linalg.norm(to_dest))
    speed = min(MAX_SPEED, math.sqrt(2.0 * 0.7 * MAX_ACCEL * dist))
    v_des = to_dest / max(dist, 1e-6) * speed
    vel = obs[6:8].astype(np.float64) * MAX_SPEED
    return np.clip((v_des - vel) / MAX_ACCEL, -1.0, 1.0).astype(np.float32)


def test_straight_flight_arrives_in_free_stage(free_env):
    for seed in (0, 1):
        obs, _ = free_env.reset(seed=seed)
        total = 0.0
        for _ in range(800):
            obs, reward, terminated, truncated, info = free_env.step(_fly_to_destination(obs))
            total += reward
            if terminated or truncated:
                break
        assert terminated and not truncated
        assert info["arrived"] and info["status"] == "arrived"
        assert not any(info[k] for k in EVENT_KEYS if k != "arrived")
        assert total > 20.0  # the arrival reward plus well-aimed steps
        with pytest.raises(RuntimeError, match="reset"):
            free_env.step(np.zeros(2, np.float32))


@pytest.mark.parametrize("stage", ["free", "dense"])
def test_random_episode_stays_in_observation_space(stage):
    env = JaxUamEnv(stage)
    env.action_space.seed(1)
    obs, _ = env.reset(seed=1)
    assert obs in env.observation_space
    for _ in range(800):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert obs in env.observation_space, obs
        assert isinstance(reward, float) and math.isfinite(reward)
        assert all(type(info[k]) is bool for k in EVENT_KEYS)
        if terminated or truncated:
            break
    assert terminated or truncated
    assert terminated != truncated
    assert truncated == info["timed_out"]


def test_raw_observations_respect_the_bounds():
    # The adapter clips to the bounds; check that the unclipped JAX observation is inside them up
    # to float32 rounding, so the clip never hides a real excursion. Fly straight out of the
    # airspace at full speed to reach the largest d_f.
    import jax

    from jaxuam.airspace.env import AirspaceEnv

    env = JaxUamEnv("free")
    observe = jax.jit(AirspaceEnv(env.limits).observe)
    obs, _ = env.reset(seed=5)
    away = -np.sign(obs[0:2]).astype(np.float32)
    high = env.observation_space.high
    for _ in range(800):
        _, _, terminated, truncated, info = env.step(away)
        raw = np.asarray(observe(env.state, env.params))[0]
        assert np.all(np.abs(raw) <= high + 1e-6), raw
        if terminated or truncated:
            break
    assert info["exited"]


def test_bad_action_flagged(free_env):
    free_env.reset(seed=0)
    obs, _, _, _, info = free_env.step(np.array([np.nan, 0.0], np.float32))
    assert info["bad_action"]
    assert np.all(np.isfinite(obs))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"stage": "swarm"},
        {"stage": "free", "scenario_overrides": {"n_uavs": 2}, "limits_overrides": {"max_uavs": 2}},
        {"stage": "free", "limits_overrides": {"max_uavs": 4}},
        {"stage": "nowhere"},
        {"stage": "free", "render_mode": "human"},
    ],
)
def test_refusals(kwargs):
    with pytest.raises(ValueError):
        JaxUamEnv(**kwargs)


def test_swarm_message_is_clear():
    with pytest.raises(ValueError, match="single-agent"):
        JaxUamEnv("swarm")


def test_import_without_gymnasium_names_the_extra(monkeypatch):
    import importlib
    import sys

    monkeypatch.setitem(sys.modules, "gymnasium", None)  # makes `import gymnasium` fail
    monkeypatch.delitem(sys.modules, "jaxuam.gym_env")
    with pytest.raises(ImportError, match=r"pip install jaxuam\[gym\]"):
        importlib.import_module("jaxuam.gym_env")
