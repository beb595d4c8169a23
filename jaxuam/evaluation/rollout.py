"""The one closed-loop engine: a controller flies many airspaces, one ``while_loop``.

Evaluation (``train.py --evaluate``), the recorded trajectories of the figures, the demo and
the capacity sweep all fly through ``fly``. Per airspace it keeps a ``FlightLog`` (return,
distance flown, flight time, collision kinds, conflicts and losses of separation);
``jaxuam.evaluation.tally`` turns final statuses and logs into rates.

The loop stops once no UAV of any airspace flies (or after ``max_steps``). Options:

* ``compact`` and ``compact_uavs``: once the live airspaces fit in ``1/f`` of the batch (for
  each factor ``f`` of ``compact``), they are gathered into a smaller batch that finishes the
  run (a few UAVs hovering until the time-out then no longer keep the whole batch stepping);
  once the UAVs in play of every live airspace fit in ``1/f`` of its slots (``compact_uavs``),
  they are gathered into fewer slots (landed UAVs no longer cost a slot). Results are put back
  in place (``jaxuam.evaluation.compaction``).
* ``record``: also return every step's positions, velocities, accelerations and statuses
  (the loop then runs all ``max_steps``, so moving obstacles keep moving after the last UAV).
* ``report(t, flying)``: called inside the loop every ``REPORT_EVERY_STEPS`` steps, and once at
  the end (``flying`` is then 0), for progress.

Params leaves are either scalars, shared by every airspace, or (B,) arrays, one value per
airspace (the sweep's per-airspace entity counts).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jaxuam.airspace import state as airspace_state
from jaxuam.airspace.env import AirspaceEnv
from jaxuam.airspace.state import AirspaceState
from jaxuam.config import EnvLimits, EnvParams
from jaxuam.control.base import Controller, bind_limits, reads_far_grid
from jaxuam.evaluation import compaction, flightlog
from jaxuam.evaluation.compaction import Stage
from jaxuam.evaluation.flightlog import FlightLog, empty_log, update_log

INIT_BATCH = 64
"""Airspaces reset at once (bounds the memory of the reset: placement checks 136 candidates per
entity against every endpoint, 2 MB per airspace of 64 UAVs and 30 obstacles, and a planner's
route graph about 1 MB per airspace of 50 zones while it is built)."""

REPORT_EVERY_STEPS = 25
"""A running rollout reports its step to ``report`` this often."""

@struct.dataclass
class Flown:
    """End of a batch of episodes (batch axis first).

    Attributes:
        state: final ``AirspaceState`` of every airspace.
        log: the ``FlightLog`` of every airspace.
        memory: the controllers' final memory.
        steps: loop steps run (scalar).
        trace: with ``record``: per step ``pos``, ``vel``, ``accel_mps2`` (T + 1, B, U, 2),
            ``status`` (T + 1, B, U) and ``dyn_pos`` (T + 1, B, D, 2), step 0 the reset;
            else ``None``.
    """

    state: AirspaceState
    log: FlightLog
    memory: Any
    steps: jax.Array
    trace: dict | None = None


@struct.dataclass
class _Carry:
    obs: jax.Array
    state: AirspaceState
    memory: Any
    log: FlightLog
    params: EnvParams


def params_axes(params: EnvParams) -> EnvParams:
    """``vmap`` axes of ``params``: 0 for a per-airspace (B,) leaf, ``None`` for a shared scalar."""
    return jax.tree_util.tree_map(lambda x: 0 if jnp.ndim(x) > 0 else None, params)


def controller_env(limits: EnvLimits, controller: Controller) -> AirspaceEnv:
    """The environment a controller flies in: ``limits`` with the controller's observation layout."""
    layout = getattr(controller, "obs_layout", None)
    if layout is None or layout == limits.obs_layout:
        return AirspaceEnv(limits)
    return AirspaceEnv(dataclasses.replace(limits, obs_layout=layout))


class _Engine:
    """The vmapped reset, act and step of one (environment, controller) pair."""

    def __init__(self, env: AirspaceEnv, controller: Controller, weights: Any, axes: EnvParams):
        self.env, self.controller, self.weights, self.axes = env, controller, weights, axes
        self.far_grid = reads_far_grid(controller)

    def start(self, state: AirspaceState, params: EnvParams) -> _Carry:
        """The carry of freshly reset airspaces ``state``: observations, memories, empty logs.

        The memories are built ``INIT_BATCH`` airspaces at a time (a planner's route graphs are
        large while they are built, small once built).
        """
        u = self.env.limits.max_uavs
        obs = jax.vmap(self.env.observe, in_axes=(0, self.axes))(state, params)
        memory = batched_map(lambda a: self.controller.init(*a),
                             (state, per_airspace(params, self.axes, state.time.shape[0])),
                             INIT_BATCH)
        log = jax.vmap(lambda _: empty_log(u, self.env.limits))(state.time)
        return _Carry(obs, state, memory, log, params)

    def step(self, c: _Carry) -> tuple[_Carry, jax.Array]:
        """One step of every airspace; also returns the (B, U, 2) actions applied."""

        def one(obs, state, memory, log, p):
            action, memory = self.controller.act(self.weights, memory, state, obs, p)
            action = jnp.where(state.flying[:, None], jnp.clip(action, -1.0, 1.0), 0.0)
            obs2, state2, reward, _, _, info = self.env.step(None, state, action, p)
            log = update_log(log, state, state2, reward, info, self.env.limits, self.far_grid)
            return obs2, state2, memory, log, action

        axes = (0, 0, 0, 0, self.axes)
        obs, state, memory, log, action = jax.vmap(one, in_axes=axes)(
            c.obs, c.state, c.memory, c.log, c.params
        )
        return _Carry(obs, state, memory, log, c.params), action


def per_airspace(params: EnvParams, axes: EnvParams, n: int) -> EnvParams:
    """``params`` with every leaf given one value per airspace (shared scalars broadcast)."""
    return jax.tree_util.tree_map(
        lambda x, ax: x if ax == 0 else jnp.broadcast_to(x, (n,) + jnp.shape(x)), params, axes)


def reset_airspaces(limits: EnvLimits, keys: jax.Array, params: EnvParams) -> AirspaceState:
    """Fresh airspaces, one per key, reset ``INIT_BATCH`` at a time.

    Placement's candidate checks are large while they run. The state does not depend on the
    controller that will fly it, so one reset can serve several controllers (the sweep's).
    """
    env = AirspaceEnv(limits)
    each = per_airspace(params, params_axes(params), keys.shape[0])
    return batched_map(lambda a: env.reset(*a)[1], (keys, each), INIT_BATCH)


def batched_map(fn: Callable, xs: Any, batch: int) -> Any:
    """``vmap(fn)(xs)`` computed ``batch`` rows at a time (a ``lax.map`` over padded batches).

    Unlike ``lax.map(..., batch_size=)`` it accepts outputs with a zero-sized axis (a state
    without obstacle slots).
    """
    n = jax.tree_util.tree_leaves(xs)[0].shape[0]
    batch = max(1, min(batch, n))
    chunks = -(-n // batch)
    take = jnp.minimum(jnp.arange(chunks * batch), n - 1)  # pad with copies of the last row
    split = jax.tree_util.tree_map(lambda x: x[take].reshape((chunks, batch) + x.shape[1:]), xs)
    out = jax.lax.map(jax.vmap(fn), split)
    return jax.tree_util.tree_map(lambda y: y.reshape((chunks * batch,) + y.shape[2:])[:n], out)


def _gather(c: _Carry, idx: jax.Array) -> _Carry:
    """The airspaces ``idx`` of ``c`` (shared scalar params stay as they are)."""
    return jax.tree_util.tree_map(lambda x: x[idx] if jnp.ndim(x) > 0 else x, c)


def _scatter(c: _Carry, idx: jax.Array, small: _Carry) -> _Carry:
    """``c`` with its airspaces ``idx`` set from ``small``."""
    return jax.tree_util.tree_map(
        lambda x, y: x.at[idx].set(y) if jnp.ndim(x) > 0 else x, c, small
    )


def _check_memory(memory: Any, n_uavs: int) -> None:
    """Refuse a controller memory without the UAV axis first (after the airspaces') in a leaf."""
    for leaf in jax.tree_util.tree_leaves(memory):
        if jnp.ndim(leaf) < 2 or leaf.shape[1] != n_uavs:
            raise ValueError(f"a controller memory leaf of shape {jnp.shape(leaf)} has no UAV "
                             f"axis of {n_uavs} after the airspaces': it cannot fly with "
                             "compact_uavs (jaxuam.control.base: memory)")


def _take_uavs(c: _Carry, width: int) -> tuple[_Carry, jax.Array]:
    """``c`` in ``width`` UAV slots per airspace, and the (B, width) slots kept."""
    in_play = c.state.in_play
    _check_memory(c.memory, in_play.shape[1])
    idx = jax.vmap(compaction.in_play_first, in_axes=(0, None))(in_play, width)

    def one(obs, state, memory, log, keep, ip):
        return (obs[keep], airspace_state.take_uavs(state, keep),
                compaction.take_rows(memory, keep), flightlog.take_uavs(log, keep, ip))

    obs, state, memory, log = jax.vmap(one)(c.obs, c.state, c.memory, c.log, idx, in_play)
    return _Carry(obs, state, memory, log, c.params), idx


def _put_uavs(c: _Carry, idx: jax.Array, small: _Carry) -> _Carry:
    """``small`` (``_take_uavs(c, ...)`` flown on) back in ``c``'s UAV slots."""

    def one(obs, state, memory, log, keep, s_obs, s_state, s_memory, s_log):
        return (obs.at[keep].set(s_obs), airspace_state.put_uavs(state, keep, s_state),
                compaction.put_rows(memory, keep, s_memory),
                flightlog.put_uavs(log, keep, s_log))

    obs, state, memory, log = jax.vmap(one)(c.obs, c.state, c.memory, c.log, idx, small.obs,
                                            small.state, small.memory, small.log)
    return _Carry(obs, state, memory, log, small.params)


def _steps_until(engine: _Engine, c: _Carry, t: jax.Array, max_steps, until: Stage | None,
                 report: Callable | None) -> tuple[jax.Array, _Carry]:
    """Step until no UAV flies, ``max_steps``, or (``until``) the carry fits that stage."""

    def cond(carry):
        t, c = carry
        go = (t < max_steps) & ~jnp.all(c.state.done)
        return go if until is None else go & ~compaction.fits(c.state.in_play, until)

    def body(carry):
        t, c = carry
        c, _ = engine.step(c)
        t = t + 1
        if report is not None:
            flying = jnp.sum(c.state.flying, dtype=jnp.int32)
            jax.lax.cond(t % REPORT_EVERY_STEPS == 0, lambda: report(t, flying), lambda: None)
        return t, c

    return jax.lax.while_loop(cond, body, (t, c))


def _run_compacted(engine_at: Callable[[int], _Engine], c: _Carry, max_steps,
                   stages: tuple[Stage, ...], report: Callable | None,
                   ) -> tuple[jax.Array, _Carry]:
    """Step to the end through ``stages`` (``compaction.schedule``), each once the carry fits.

    ``engine_at(u)``: the engine of airspaces of ``u`` UAV slots.
    """

    def go(c, t, k):
        engine = engine_at(stages[k].uavs)
        if k + 1 == len(stages):
            return _steps_until(engine, c, t, max_steps, None, report)
        here, nxt = stages[k], stages[k + 1]
        t, c = _steps_until(engine, c, t, max_steps, nxt, report)
        kept = c
        if nxt.airspaces < here.airspaces:
            rows = compaction.live_first(~c.state.done, nxt.airspaces)
            kept = _gather(c, rows)
        small = kept
        if nxt.uavs < here.uavs:
            small, slots = _take_uavs(kept, nxt.uavs)
        t, small = go(small, t, k + 1)
        if nxt.uavs < here.uavs:
            small = _put_uavs(kept, slots, small)
        if nxt.airspaces < here.airspaces:
            small = _scatter(c, rows, small)
        return t, small

    return go(c, jnp.zeros((), jnp.int32), 0)


def _run_recorded(engine: _Engine, c: _Carry, max_steps: int,
                  a_max: jax.Array) -> tuple[jax.Array, _Carry, dict]:
    """Step all ``max_steps`` and keep every step's positions, velocities and statuses."""

    def body(c, _):
        c, action = engine.step(c)
        s = c.state
        return c, (s.pos, s.vel, action * a_max, s.status, s.dyn_pos)

    s0 = c.state
    c, (pos, vel, acc, status, dyn) = jax.lax.scan(body, c, None, length=max_steps)
    trace = {
        "pos": jnp.concatenate([s0.pos[None], pos]),
        "vel": jnp.concatenate([s0.vel[None], vel]),
        "accel_mps2": jnp.concatenate([acc, jnp.zeros_like(acc[:1])]),
        "status": jnp.concatenate([s0.status[None], status]),
        "dyn_pos": jnp.concatenate([s0.dyn_pos[None], dyn]),
    }
    return jnp.asarray(max_steps, jnp.int32), c, trace


def fly(limits: EnvLimits, controller: Controller, weights: Any, keys: jax.Array | None,
        params: EnvParams, *, max_steps: int | None = None, compact: tuple[int, ...] = (),
        compact_uavs: tuple[int, ...] = (), record: bool = False, report: Callable | None = None,
        start: AirspaceState | None = None) -> Flown:
    """Fly ``controller`` in ``len(keys)`` fresh airspaces until every UAV has ended.

    A pure function (call it under ``jit``; ``make_rollout`` does). ``start``: airspaces already
    reset (``reset_airspaces``), flown instead of resetting from ``keys``. ``max_steps`` defaults
    to the params' episode length; with ``record`` it must be given, as a Python int (the length
    of the recorded arrays). See the module docstring for ``compact``, ``record`` and ``report``.
    """
    if record and (compact or compact_uavs or max_steps is None):
        raise ValueError("a recorded rollout needs a Python int max_steps and no compaction")
    axes = params_axes(params)

    def engine_at(n_uavs: int) -> _Engine:
        lim = limits if n_uavs == limits.max_uavs else dataclasses.replace(limits, max_uavs=n_uavs)
        bound = bind_limits(controller, lim)
        return _Engine(controller_env(lim, bound), bound, weights, axes)

    engine = engine_at(limits.max_uavs)
    steps = params.physics.max_steps if max_steps is None else max_steps
    c = engine.start(reset_airspaces(limits, keys, params) if start is None else start, params)
    trace = None
    if record:
        t, c, trace = _run_recorded(engine, c, steps, params.physics.max_accel_mps2)
    else:
        stages = compaction.schedule(c.state.time.shape[0], limits.max_uavs, compact, compact_uavs)
        t, c = _run_compacted(engine_at, c, steps, stages, report)
        if report is not None:  # the end: no UAV flies any more
            report(t, jnp.sum(c.state.flying, dtype=jnp.int32))
    return Flown(state=c.state, log=c.log, memory=c.memory, steps=t, trace=trace)


def make_rollout(limits: EnvLimits, controller: Controller, **options):
    """Jitted ``rollout(keys, params, weights=None) -> Flown``: one airspace per key.

    ``weights`` and ``params`` are traced, so one compiled rollout serves every policy of one
    architecture and every params of one structure. ``options`` go to ``fly``.
    """

    @jax.jit
    def rollout(keys: jax.Array, params: EnvParams, weights: Any = None) -> Flown:
        return fly(limits, controller, weights, keys, params, **options)

    return rollout
