"""The one closed-loop engine: a controller flies many airspaces, one ``while_loop``.

Evaluation (``train.py --evaluate``), the recorded trajectories of the figures, the demo and
the capacity sweep all fly through ``fly``. Per airspace it keeps a ``FlightLog`` (return,
distance flown, flight time, collision kinds, conflicts and losses of separation);
``jaxuam.evaluation.tally`` turns final statuses and logs into rates.

The loop stops once no UAV of any airspace flies (or after ``max_steps``). Options:

* ``compact``: once the live airspaces fit in ``1/f`` of the batch (for each factor ``f``),
  they are gathered into a smaller batch that finishes the run (a few UAVs hovering until the
  time-out then no longer keep the whole batch stepping); results are put back in place.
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

from jaxuam.airspace import neighbours as nb
from jaxuam.airspace.env import AirspaceEnv
from jaxuam.airspace.sensing import obstacle_positions
from jaxuam.airspace.state import AirspaceState
from jaxuam.config import EnvLimits, EnvParams
from jaxuam.control.base import Controller, bind_limits
from jaxuam.evaluation.separation import PairLog, PartnerLog, empty_pairs, pair_step

INIT_BATCH = 64
"""Airspaces reset at once (bounds the memory of the reset: placement checks 136 candidates per
entity against every endpoint, 2 MB per airspace of 64 UAVs and 30 obstacles, and a planner's
route graph about 1 MB per airspace of 50 zones while it is built)."""

REPORT_EVERY_STEPS = 25
"""A running rollout reports its step to ``report`` this often."""

COMPACT_FACTORS = (2, 8)
"""The compaction of the sweep and the in-loop evaluation: a batch shrinks to 1/2, then 1/8 of its
airspaces once its live ones fit. More stages compile more copies of the step; these two pay for
themselves."""


@struct.dataclass
class FlightLog:
    """What one airspace's episode did, per UAV (U,) unless noted.

    Attributes:
        episode_return: summed reward.
        flown_m: distance flown, metres.
        flight_steps: steps flown.
        collided_uav: its collision involved another UAV.
        collided_obstacle: its collision involved a static or dynamic obstacle.
        pairs: conflicts and losses of separation between UAVs (``jaxuam.evaluation.separation``).
        neighbour_overflow: () bool, a neighbour grid overflowed at some step of the episode
            (``jaxuam.airspace.neighbours``): its results may have missed a neighbour.
    """

    episode_return: jax.Array
    flown_m: jax.Array
    flight_steps: jax.Array
    collided_uav: jax.Array
    collided_obstacle: jax.Array
    pairs: PairLog | PartnerLog
    neighbour_overflow: jax.Array


def empty_log(n_uavs: int, limits: EnvLimits | None = None) -> FlightLog:
    """The log of one airspace before its first step (``limits``: its neighbour grids)."""
    zb = jnp.zeros((n_uavs,), bool)
    return FlightLog(
        episode_return=jnp.zeros((n_uavs,), jnp.float32), flown_m=jnp.zeros((n_uavs,), jnp.float32),
        flight_steps=jnp.zeros((n_uavs,), jnp.int32), collided_uav=zb, collided_obstacle=zb,
        pairs=empty_pairs(n_uavs, None if limits is None else limits.neighbours),
        neighbour_overflow=jnp.zeros((), bool),
    )


def update_log(log: FlightLog, before: AirspaceState, after: AirspaceState, reward: jax.Array,
               info: dict, limits: EnvLimits | None = None) -> FlightLog:
    """The log of one airspace after the step ``before -> after`` (``limits``: its grids)."""
    grid = None if limits is None else limits.neighbours
    extent = None if limits is None else limits.extent_m
    flying = before.flying
    pairs = pair_step(log.pairs, after.pos, after.vel, flying, extent, grid)
    overflow = log.neighbour_overflow | info["neighbour_overflow"]
    if grid is not None:  # the far grid of the controllers, and the pair log's own
        pos, on = obstacle_positions(before)
        overflow = overflow | pairs.overflow | nb.overflowed(
            before.pos, pos, on, grid.far_m, limits.extent_m, grid.far_slots, flying)
    dx = after.pos[:, 0] - before.pos[:, 0]
    dy = after.pos[:, 1] - before.pos[:, 1]
    return FlightLog(
        episode_return=log.episode_return + reward,
        flown_m=log.flown_m + jnp.where(flying, jnp.sqrt(dx * dx + dy * dy), 0.0),
        flight_steps=log.flight_steps + flying.astype(jnp.int32),
        collided_uav=log.collided_uav | info["collided_uav"],
        collided_obstacle=log.collided_obstacle | info["collided_static"] | info["collided_dynamic"],
        pairs=pairs,
        neighbour_overflow=overflow,
    )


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
            log = update_log(log, state, state2, reward, info, self.env.limits)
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


def _live(c: _Carry) -> jax.Array:
    """(B,) airspaces with a UAV still flying (or, on a map, waiting to depart)."""
    return ~c.state.done


def _gather(c: _Carry, idx: jax.Array) -> _Carry:
    return jax.tree_util.tree_map(lambda x: x[idx] if jnp.ndim(x) > 0 else x, c)


def _scatter(c: _Carry, idx: jax.Array, small: _Carry) -> _Carry:
    return jax.tree_util.tree_map(
        lambda x, y: x.at[idx].set(y) if jnp.ndim(x) > 0 else x, c, small
    )


def _steps_until(engine: _Engine, c: _Carry, t: jax.Array, max_steps, cap: int | None,
                 report: Callable | None) -> tuple[jax.Array, _Carry]:
    """Step until no UAV flies, ``max_steps``, or (``cap``) the live airspaces fit in ``cap``."""

    def cond(carry):
        t, c = carry
        n_live = jnp.sum(_live(c), dtype=jnp.int32)
        go = (t < max_steps) & (n_live > 0)
        return go if cap is None else go & (n_live > cap)

    def body(carry):
        t, c = carry
        c, _ = engine.step(c)
        t = t + 1
        if report is not None:
            flying = jnp.sum(c.state.flying, dtype=jnp.int32)
            jax.lax.cond(t % REPORT_EVERY_STEPS == 0, lambda: report(t, flying), lambda: None)
        return t, c

    return jax.lax.while_loop(cond, body, (t, c))


def _run_compacted(engine: _Engine, c: _Carry, max_steps, compact: tuple[int, ...],
                   report: Callable | None) -> tuple[jax.Array, _Carry]:
    """Step to the end, gathering the live airspaces into the next smaller batch as they fit."""
    n = c.state.time.shape[0]
    caps = sorted({-(-n // f) for f in compact if -(-n // f) < n}, reverse=True)

    def go(c, t, caps):
        if not caps:
            return _steps_until(engine, c, t, max_steps, None, report)
        t, c = _steps_until(engine, c, t, max_steps, caps[0], report)
        idx = jnp.argsort(~_live(c), stable=True)[:caps[0]]  # the live airspaces first
        t, small = go(_gather(c, idx), t, caps[1:])
        return t, _scatter(c, idx, small)

    return go(c, jnp.zeros((), jnp.int32), caps)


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
        record: bool = False, report: Callable | None = None,
        start: AirspaceState | None = None) -> Flown:
    """Fly ``controller`` in ``len(keys)`` fresh airspaces until every UAV has ended.

    A pure function (call it under ``jit``; ``make_rollout`` does). ``start``: airspaces already
    reset (``reset_airspaces``), flown instead of resetting from ``keys``. ``max_steps`` defaults
    to the params' episode length; with ``record`` it must be given, as a Python int (the length
    of the recorded arrays). See the module docstring for ``compact``, ``record`` and ``report``.
    """
    if record and (compact or max_steps is None):
        raise ValueError("a recorded rollout needs a Python int max_steps and no compaction")
    controller = bind_limits(controller, limits)
    engine = _Engine(controller_env(limits, controller), controller, weights, params_axes(params))
    steps = params.physics.max_steps if max_steps is None else max_steps
    c = engine.start(reset_airspaces(limits, keys, params) if start is None else start, params)
    trace = None
    if record:
        t, c, trace = _run_recorded(engine, c, steps, params.physics.max_accel_mps2)
    else:
        t, c = _run_compacted(engine, c, steps, compact, report)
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
