"""The gymnasium adapter: API conformance, seeding, bounds, a solvable episode, refusals."""

from __future__ import annotations

import math
import subprocess
import sys
import warnings

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from conftest import subprocess_env  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402

from jaxuam.gym_env import ENV_ID, EVENT_KEYS, JaxUamEnv, register_envs  # noqa: E402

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
        {"stage": "free", "render_mode": "ansi"},
    ],
)
def test_refusals(kwargs):
    with pytest.raises(ValueError):
        JaxUamEnv(**kwargs)


def test_swarm_message_is_clear():
    with pytest.raises(ValueError, match="single-agent"):
        JaxUamEnv("swarm")


def test_the_route_reward_is_refused_as_the_trainers():
    with pytest.raises(ValueError, match="reward 'route' is the trainer's"):
        JaxUamEnv("ppz", reward="route")


def test_import_without_gymnasium_names_the_extra(monkeypatch):
    import importlib
    import sys

    monkeypatch.setitem(sys.modules, "gymnasium", None)  # makes `import gymnasium` fail
    monkeypatch.delitem(sys.modules, "jaxuam.gym_env")
    with pytest.raises(ImportError, match=r"pip install jaxuam\[gym\]"):
        importlib.import_module("jaxuam.gym_env")


# --------------------------------------------------------------- gymnasium registration ------

def _wrapper_names(env) -> list[str]:
    names = []
    while isinstance(env, gym.Wrapper):
        names.append(type(env).__name__)
        env = env.env
    return names


def test_gym_make_builds_the_stage_with_the_standard_wrappers_only():
    assert ENV_ID == "jaxuam/Airspace-v0"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the passive checker's warnings too
        env = gym.make("jaxuam/Airspace-v0", stage="ppz")
        assert isinstance(env.unwrapped, JaxUamEnv) and env.unwrapped.stage == "ppz"
        assert env.unwrapped.params.scenario.n_ppz == 3
        # No TimeLimit: the environment truncates by itself at max_steps.
        assert "TimeLimit" not in _wrapper_names(env)
        assert env.spec.id == ENV_ID and env.spec.max_episode_steps is None
        assert env.spec.kwargs == {"stage": "ppz"}
        raw = JaxUamEnv("ppz")
        assert env.observation_space == raw.observation_space
        assert env.action_space == raw.action_space
        obs, info = env.reset(seed=4)
        np.testing.assert_array_equal(obs, raw.reset(seed=4)[0])
        env.action_space.seed(0)
        for _ in range(5):
            action = env.action_space.sample()
            out = env.step(action)
            ref = raw.step(action)
            np.testing.assert_array_equal(out[0], ref[0])
            assert out[1:] == ref[1:]
            if out[2] or out[3]:
                break
        env.close()


def test_made_env_truncates_at_max_steps_exactly_as_the_env_does():
    env = gym.make(ENV_ID, stage="free")
    max_steps = int(env.unwrapped.params.physics.max_steps)
    assert max_steps == 800
    env.reset(seed=0)
    hover = np.zeros(2, np.float32)  # never arrives: the episode ends by the time-out
    steps, terminated, truncated = 0, False, False
    while not (terminated or truncated) and steps < max_steps + 5:
        _, _, terminated, truncated, info = env.step(hover)
        steps += 1
    assert steps == max_steps and truncated and not terminated and info["timed_out"]


def test_gym_make_vec_sync_steps_two_envs():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        envs = gym.make_vec("jaxuam/Airspace-v0", num_envs=2, vectorization_mode="sync", stage="free")
    try:
        assert envs.num_envs == 2
        assert envs.single_observation_space.shape == (8,)
        assert envs.observation_space.shape == (2, 8) and envs.action_space.shape == (2, 2)
        obs, _ = envs.reset(seed=0)
        assert obs.shape == (2, 8) and obs.dtype == np.float32
        assert not np.array_equal(obs[0], obs[1])  # sub-environments seeded 0 and 1
        envs.action_space.seed(0)
        for _ in range(4):
            obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
            assert obs.shape == (2, 8) and reward.shape == (2,)
            assert terminated.shape == truncated.shape == (2,) and terminated.dtype == bool
            assert np.all(np.isfinite(reward))
            assert all(o in envs.single_observation_space for o in obs)
    finally:
        envs.close()


def test_registration_is_idempotent():
    spec = gym.spec(ENV_ID)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # gymnasium warns when an id is registered twice
        register_envs()
        register_envs()
    assert gym.spec(ENV_ID) == spec
    assert sum(1 for k in gym.registry if k.startswith("jaxuam/")) == 1


PLAIN_GYMNASIUM = """
import importlib, sys, warnings
import gymnasium as gym
assert "jaxuam.gym_env" not in sys.modules and "jaxuam/Airspace-v0" not in gym.registry
warnings.simplefilter("error")
# gymnasium 1.x loads no plugin entry points: "module:id" imports the module that registers it.
env = gym.make("jaxuam.gym_env:jaxuam/Airspace-v0", stage="ppz")
assert env.unwrapped.stage == "ppz"
import jaxuam.gym_env
importlib.reload(jaxuam.gym_env)  # a second import registers nothing twice
env = gym.make("jaxuam/Airspace-v0")
print("ok", env.unwrapped.stage, env.observation_space.shape)
"""


def test_plain_gymnasium_makes_the_env_through_its_module_and_reimport_does_not_warn():
    out = subprocess.run([sys.executable, "-c", PLAIN_GYMNASIUM], capture_output=True, text=True,
                         env=subprocess_env(), timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok free (8,)"


def test_a_layout_that_shows_a_flight_plan_is_refused():
    with pytest.raises(ValueError, match="shows a flight plan"):
        JaxUamEnv("ppz", limits_overrides={"obs_layout": "route"})


_VEC_SCRIPT = """
import sys
import gymnasium as gym
import jaxuam.gym_env  # noqa: F401
envs = gym.make_vec("jaxuam/Airspace-v0", num_envs=2, vectorization_mode="async",
                    vector_kwargs={"context": sys.argv[1]})
obs, _ = envs.reset(seed=0)
obs, reward, terminated, truncated, _ = envs.step(envs.action_space.sample())
print("stepped", obs.shape, reward.shape)
envs.close()
"""


def test_async_vectorisation_works_with_spawn():
    done = subprocess.run([sys.executable, "-c", _VEC_SCRIPT, "spawn"],
                          capture_output=True, text=True, timeout=240, env=subprocess_env())
    assert done.returncode == 0, done.stderr[-2000:]
    assert "stepped (2, 8) (2,)" in done.stdout


@pytest.mark.parametrize("context", [None, "fork"])
def test_async_vectorisation_that_forks_raises_the_message_in_the_caller(context):
    # The parent's own environment (gymnasium builds one for the spaces) refuses before any
    # worker is forked: the caller gets the message, not a BrokenPipeError from a dead worker.
    if "fork" not in __import__("multiprocessing").get_all_start_methods():
        pytest.skip("no fork on this platform")
    if context is None and __import__("multiprocessing").get_start_method() != "fork":
        pytest.skip("the default context does not fork here")
    kwargs = {} if context is None else {"vector_kwargs": {"context": context}}
    with pytest.raises(RuntimeError, match="cannot run in a forked process"):
        gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="async", **kwargs)


def test_an_env_built_in_a_forked_process_refuses(monkeypatch):
    import jaxuam.gym_env as gym_env

    monkeypatch.setattr(gym_env, "IMPORT_PID", -1)
    with pytest.raises(RuntimeError, match="cannot run in a forked process"):
        JaxUamEnv("free")
