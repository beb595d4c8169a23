"""Hypothesis invariants over random seeds, stages and action sequences (extremes, NaN, inf).

For every rollout: the speed never exceeds 70 m/s, the state stays finite, and each UAV's status
goes from FLYING to exactly one end state and never changes again (absent slots stay absent);
an ended UAV is frozen; terminated / truncated mark exactly the step of the change.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from conftest import MAX_SPEED, SINGLE_STAGES, compiled, stage, to_np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from jaxuam.airspace import ABSENT, END_STATES, FLYING, TIMED_OUT
from jaxuam.config import as_float32

T = 48  # steps per rollout (the same T as every other rollout in the suite: one compile)
SEGMENTS = 6  # the drawn actions are held for T / SEGMENTS steps each (sustained pushes)
# The special values as the float32 they are (hypothesis refuses a Python float that float32
# cannot hold exactly, such as 1e30 or 1e-30).
SPECIAL = [np.float32(v) for v in (np.nan, np.inf, -np.inf, 1e30, -1e30, 5.0, -5.0, 1.0, -1.0, 0.0,
                                   1e-30)]

action_values = st.one_of(
    st.floats(-1.0, 1.0, width=32),
    st.sampled_from(SPECIAL),
    st.floats(width=32, allow_nan=True, allow_infinity=True),
)

SETTINGS = settings(
    max_examples=12, deadline=None, derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


@functools.cache
def _swarm_params(n_uavs: int):
    return stage("swarm", n_uavs=n_uavs)


def _with_max_steps(params, max_steps):
    return as_float32(params.replace(physics=params.physics.replace(max_steps=max_steps)))


def _run(limits, params, seed, segs):
    acts = np.repeat(np.asarray(segs, np.float32), T // SEGMENTS, axis=0)
    out = to_np(compiled(limits).rollout(jax.random.PRNGKey(seed), params, jnp.asarray(acts)))
    return acts, out


def _check_invariants(params, acts, out):
    vel, pos = out["vel"], out["pos"]
    # Speed cap, every step, every slot.
    assert np.linalg.norm(vel.astype(np.float64), axis=-1).max() <= MAX_SPEED + 1e-3
    # Finite state and outputs.
    for k in ("pos", "vel", "obs", "reward", "dyn_offset"):
        assert np.all(np.isfinite(out[k])), k
    assert np.all(np.abs(out["dyn_offset"]) <= out["init"].dyn_half_path + 1e-3)
    np.testing.assert_array_equal(out["time"], np.arange(1, T + 1))
    # Status: FLYING -> exactly one end state, once, forever; ABSENT stays ABSENT.
    status = np.concatenate([out["init"].status[None], out["status"]], axis=0)  # (T+1, U)
    all_pos = np.concatenate([out["init"].pos[None], pos], axis=0)
    n_uavs = int(params.scenario.n_uavs)
    assert np.all(status[0, :n_uavs] == FLYING) and np.all(status[:, n_uavs:] == ABSENT)
    changed = status[1:] != status[:-1]  # (T, U)
    assert np.all(changed.sum(axis=0) <= 1)
    t_change, u_change = np.nonzero(changed)
    for t, u in zip(t_change, u_change, strict=True):
        assert status[t, u] == FLYING
        assert status[t + 1, u] in END_STATES
        assert np.all(status[t + 1:, u] == status[t + 1, u])
        # Frozen from the end of the ending step on.
        assert np.all(all_pos[t + 1:, u] == all_pos[t + 1, u])
    # terminated / truncated fire exactly at the change (truncated only for a time-out).
    new = status[1:]
    np.testing.assert_array_equal(out["terminated"], changed & (new != TIMED_OUT))
    np.testing.assert_array_equal(out["truncated"], changed & (new == TIMED_OUT))
    # Non-flying UAVs earn nothing; bad actions are flagged only for flying UAVs.
    flying_before = status[:-1] == FLYING
    assert np.all(out["reward"][~flying_before] == 0.0)
    bad = ~np.all(np.isfinite(acts), axis=-1)
    np.testing.assert_array_equal(out["bad_action"], bad & flying_before)
    # A time-out happens at max_steps for anyone still flying.
    max_steps = int(params.physics.max_steps)
    if max_steps <= T:
        assert not np.any(status[max_steps] == FLYING)


@SETTINGS
@given(
    name=st.sampled_from(SINGLE_STAGES),
    seed=st.integers(0, 2**31 - 1),
    max_steps=st.sampled_from([5, 20, 40, 800]),
    segs=arrays(np.float32, (SEGMENTS, 1, 2), elements=action_values),
)
def test_single_uav_stage_invariants(name, seed, max_steps, segs):
    limits, params = stage(name)
    params = _with_max_steps(params, max_steps)
    acts, out = _run(limits, params, seed, segs)
    _check_invariants(params, acts, out)


@SETTINGS
@given(
    n_uavs=st.sampled_from([1, 2, 10, 20]),
    seed=st.integers(0, 2**31 - 1),
    max_steps=st.sampled_from([10, 40, 800]),
    segs=arrays(np.float32, (SEGMENTS, 20, 2), elements=action_values),
)
def test_swarm_invariants(n_uavs, seed, max_steps, segs):
    limits, params = _swarm_params(n_uavs)
    params = _with_max_steps(params, max_steps)
    acts, out = _run(limits, params, seed, segs)
    _check_invariants(params, acts, out)


@settings(max_examples=8, deadline=None, derandomize=True)
@given(
    seed=st.integers(0, 2**31 - 1),
    push=st.tuples(st.sampled_from([np.float32(v) for v in (-1.0, 1.0, 1e30, -np.inf)]),
                   st.sampled_from([np.float32(v) for v in (-1.0, 1.0, 0.5, -0.5)])),
)
def test_sustained_push_hits_the_cap_and_ends_the_flight(seed, push):
    # A push held for 48 s reaches the speed cap (unless the flight ends first) and stays under
    # it; a non-finite push is zero acceleration: the UAV hovers.
    limits, params = stage("dense")
    a = np.asarray(push, np.float32)
    segs = np.broadcast_to(a, (SEGMENTS, 1, 2))
    acts, out = _run(limits, params, seed, segs)
    _check_invariants(params, acts, out)
    speed = np.linalg.norm(out["vel"][:, 0], axis=-1)
    if np.all(np.isfinite(a)):
        assert speed.max() >= MAX_SPEED - 1e-3 or out["status"][-1, 0] != FLYING
    else:
        assert speed.max() == 0.0
