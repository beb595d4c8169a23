"""Sustained demand: a controller flies each airspace's stream of flights for hours, one ``while_loop``.

Where ``rollout.fly`` flies a burst (N UAVs take off together and the airspace empties), this
engine keeps the airspace in steady state: every airspace has a Poisson stream of flights
(``airspace.stream``) and U UAV slots; a flight takes off when it is due, its origin is clear and
a slot is free (``airspace.slots``), and its slot is free again once it has ended. The steps are
the burst's (``rollout``'s engine: act, ``AirspaceEnv.step``, ``flightlog.update_log``); a flight
times out after ``max_steps`` of its own flight, holding included (the burst's episode length),
not of the run.

Time is cut into a warm-up ``[0, W0)``, discarded, and the measurement window ``[W0, W1)``. The
**measured flights** are those due in the window; the run goes on past ``W1`` (the stream too,
so they still fly in traffic) until every measured flight has ended, or ``W1 + TAIL_EPISODES``
episode lengths (the ones not ended by then are ``unfinished``). Per airspace it returns every
flight's record (``Flights``) and the window's counts (``Window``): UAV-steps flown, conflicts and
losses of separation that began in it, and the flights started, ended and airborne at ``W1``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jaxuam.airspace.env import AirspaceEnv
from jaxuam.airspace.slots import airborne, take_off
from jaxuam.airspace.state import ABSENT, FLYING, HOLDING, TIMED_OUT, AirspaceState
from jaxuam.airspace.stream import Stream, draw_stream
from jaxuam.config import EnvLimits, EnvParams
from jaxuam.control.base import Controller, bind_limits, flight_memory, reads_far_grid
from jaxuam.evaluation.flightlog import PER_UAV, FlightLog, empty_log, update_log
from jaxuam.evaluation.rollout import batched_map, controller_env
from jaxuam.evaluation.separation import total_severity

TAIL_EPISODES = 2
"""After the window the run goes on for at most this many episode lengths (``max_steps``) for its
measured flights to end: one that took off late and then timed out needs one."""

STREAM_BATCH = 8
"""Airspaces whose streams and flight memories are drawn at once (a planner's route graph)."""


@dataclass(frozen=True)
class DemandTimes:
    """The run's clock, in steps: the window ``[warmup_steps, horizon_steps)`` and the cap."""

    warmup_steps: int
    horizon_steps: int
    max_flight_steps: int

    @property
    def cap_steps(self) -> int:
        """The last step the run may take: ``TAIL_EPISODES`` flight lengths after the window."""
        return self.horizon_steps + TAIL_EPISODES * self.max_flight_steps


@struct.dataclass
class Flights:
    """Every flight of one airspace's stream (F,).

    Attributes:
        released_step: the step it took off (-1: not yet); ``slot``: the UAV slot it flew in.
        ended_step: the step its flight ended (-1: not yet).
        status: how it ended (``ABSENT`` until then).
        flown_m, flight_steps, collided_uav, collided_obstacle: its flight's log
            (``flightlog.FlightLog``), metres and steps.
        held_steps: steps it held at its destination's approach fix (``airspace.pads``).
        no_slot: it could take off at some step but found no free slot (slot overflow).
        beyond_window: it was due at some step but not considered, more flights being due than
            ``airspace.slots.DEPARTURE_WINDOW`` (window overflow; random airspaces only).
    """

    released_step: jax.Array
    slot: jax.Array
    ended_step: jax.Array
    status: jax.Array
    flown_m: jax.Array
    flight_steps: jax.Array
    collided_uav: jax.Array
    collided_obstacle: jax.Array
    held_steps: jax.Array
    no_slot: jax.Array
    beyond_window: jax.Array


@struct.dataclass
class Window:
    """One airspace's counts of the measurement window (int32 scalars unless noted).

    Attributes:
        uav_steps: UAV-steps flown in the window (the time-averaged density's numerator);
            ``held_uav_steps`` UAV-steps held in a holding stack.
        conflicts, los_events: pair-events that began in the window; ``los_severity_sum``
            (float32) their summed severity (``separation``).
        started, ended, airborne: flights that had taken off, had ended, and were flying at
            ``W1``.
        base: the pair log's (conflicts, los_events, severity) at ``W0``.
    """

    uav_steps: jax.Array
    held_uav_steps: jax.Array
    conflicts: jax.Array
    los_events: jax.Array
    los_severity_sum: jax.Array
    started: jax.Array
    ended: jax.Array
    airborne: jax.Array
    base: tuple


@struct.dataclass
class _Carry:
    obs: jax.Array
    state: AirspaceState
    memory: Any
    log: FlightLog
    slot_flight: jax.Array
    departed: jax.Array
    flights: Flights
    window: Window


@struct.dataclass
class DemandFlown:
    """End of a demand run (airspaces first): streams, flight records, window counts, steps."""

    stream: Stream
    flights: Flights
    window: Window
    state: AirspaceState
    log: FlightLog
    steps: jax.Array


def _no_flights(n: int) -> Flights:
    minus = jnp.full((n,), -1, jnp.int32)
    zb = jnp.zeros((n,), bool)
    zi = jnp.zeros((n,), jnp.int32)
    return Flights(minus, minus, minus, jnp.full((n,), ABSENT, jnp.int32),
                   jnp.zeros((n,), jnp.float32), zi, zb, zb, zi, zb, zb)


def _pair_counts(log: FlightLog) -> tuple[jax.Array, jax.Array, jax.Array]:
    return log.pairs.conflicts, log.pairs.los_events, total_severity(log.pairs)


def _empty_window() -> Window:
    z, zf = jnp.zeros((), jnp.int32), jnp.zeros((), jnp.float32)
    return Window(z, z, z, z, zf, z, z, z, (z, z, zf))


def _record_ends(flights: Flights, ended: jax.Array, slot_flight: jax.Array,
                 state: AirspaceState, log: FlightLog) -> Flights:
    """``flights`` with the flights of the slots ``ended`` (U,) this step written from their log."""
    at = jnp.where(ended, slot_flight, flights.status.shape[0])

    def put(x, v):
        return x.at[at].set(v, mode="drop")

    return flights.replace(
        ended_step=put(flights.ended_step, jnp.broadcast_to(state.time, ended.shape)),
        status=put(flights.status, state.status), flown_m=put(flights.flown_m, log.flown_m),
        flight_steps=put(flights.flight_steps, log.flight_steps),
        collided_uav=put(flights.collided_uav, log.collided_uav),
        collided_obstacle=put(flights.collided_obstacle, log.collided_obstacle),
        held_steps=put(flights.held_steps, _held(state)))


def _held(state: AirspaceState) -> jax.Array:
    """(U,) steps each UAV has held (0 without pads)."""
    if state.pads is None:
        return jnp.zeros(state.status.shape, jnp.int32)
    return state.pads.held_steps


def _window_step(w: Window, t: jax.Array, times: DemandTimes, flying: jax.Array,
                 log: FlightLog, state: AirspaceState, departed: jax.Array,
                 flights: Flights) -> Window:
    """``w`` at the start of step ``t`` (``log`` and ``state`` before it)."""
    inside = (t >= times.warmup_steps) & (t < times.horizon_steps)
    now = _pair_counts(log)
    base = jax.tree_util.tree_map(lambda b, x: jnp.where(t == times.warmup_steps, x, b),
                                  w.base, now)
    at_end = t == times.horizon_steps

    def at_horizon(old, x):
        return jnp.where(at_end, x, old)

    return Window(
        uav_steps=w.uav_steps + jnp.where(inside, jnp.sum(flying, dtype=jnp.int32), 0),
        held_uav_steps=w.held_uav_steps + jnp.where(
            inside, jnp.sum(state.status == HOLDING, dtype=jnp.int32), 0),
        conflicts=at_horizon(w.conflicts, now[0] - base[0]),
        los_events=at_horizon(w.los_events, now[1] - base[1]),
        los_severity_sum=at_horizon(w.los_severity_sum, now[2] - base[2]),
        started=at_horizon(w.started, jnp.sum(departed, dtype=jnp.int32)),
        ended=at_horizon(w.ended, jnp.sum(flights.ended_step >= 0, dtype=jnp.int32)),
        airborne=at_horizon(w.airborne, jnp.sum(airborne(state.status), dtype=jnp.int32)),
        base=base,
    )


def measured(stream: Stream, times: DemandTimes) -> jax.Array:
    """(..., F) bool: the flights due in the window (numpy or jax)."""
    return (stream.placed & (stream.depart_step >= times.warmup_steps)
            & (stream.depart_step < times.horizon_steps))


def _refill(memory: Any, fmem: Any, new: jax.Array, slot_flight: jax.Array) -> Any:
    """``memory`` with the slots ``new`` (U,) given their flights' memories ``fmem`` (F-leading)."""
    f = jnp.maximum(slot_flight, 0)

    def one(m, fm):
        return jnp.where(new.reshape((-1,) + (1,) * (m.ndim - 1)), fm[f], m)

    return jax.tree_util.tree_map(one, memory, fmem)


class _DemandEngine:
    """The per-airspace start and step of one (environment, controller) pair on a stream."""

    def __init__(self, limits: EnvLimits, controller: Controller, weights: Any,
                 times: DemandTimes):
        self.controller = bind_limits(controller, limits)
        self.env = controller_env(limits, self.controller)
        self.weights, self.times = weights, times
        self.far_grid = reads_far_grid(self.controller)
        self.reads_obs = getattr(self.controller, "obs_layout", None) is not None

    def env_params(self, params: EnvParams) -> EnvParams:
        """``params`` whose episode never times out: flights time out on their own clock."""
        return params.replace(physics=params.physics.replace(max_steps=2**30))

    def start(self, state: AirspaceState, stream: Stream, fmem: Any, params: EnvParams) -> _Carry:
        """The carry at step 0: the flights due at 0 taken off."""
        u, n = state.pos.shape[0], stream.depart_step.shape[0]
        memory = jax.tree_util.tree_map(lambda fm: fm[jnp.zeros((u,), jnp.int32)], fmem)
        c = _Carry(obs=self.env.observe(state, params), state=state, memory=memory,
                   log=empty_log(u, self.env.limits), slot_flight=jnp.full((u,), -1, jnp.int32),
                   departed=jnp.zeros((n,), bool), flights=_no_flights(n),
                   window=_empty_window())
        return self._take_off(c, jnp.zeros((u,), bool), stream, fmem, params, c.obs)

    def _take_off(self, c: _Carry, flying_before: jax.Array, stream: Stream, fmem: Any,
                  params: EnvParams, obs: jax.Array) -> _Carry:
        to = take_off(c.state, flying_before, c.slot_flight, stream, c.departed,
                      self.env.limits.scene, params.physics.dt_s)
        fresh = empty_log(to.new.shape[0], self.env.limits)
        log = c.log.replace(**{f: jnp.where(to.new, getattr(fresh, f), getattr(c.log, f))
                               for f in PER_UAV})
        at = jnp.where(to.new, to.slot_flight, to.taken.shape[0])
        flights = c.flights.replace(
            released_step=jnp.where(to.taken, to.state.time, c.flights.released_step),
            slot=c.flights.slot.at[at].set(jnp.arange(at.shape[0], dtype=jnp.int32), mode="drop"),
            no_slot=c.flights.no_slot | to.no_slot,
            beyond_window=c.flights.beyond_window | to.beyond_window)
        if self.reads_obs:
            obs = self.env.observe(to.state, params)
        return c.replace(obs=obs, state=to.state, log=log, slot_flight=to.slot_flight,
                         departed=c.departed | to.taken, flights=flights,
                         memory=_refill(c.memory, fmem, to.new, to.slot_flight))

    def step(self, c: _Carry, t: jax.Array, stream: Stream, fmem: Any,
             params: EnvParams) -> _Carry:
        """One step of one airspace, then its endings recorded and its due flights taken off."""
        p = self.env_params(params)
        state, flying = c.state, c.state.status == FLYING
        window = _window_step(c.window, t, self.times, flying, c.log, state, c.departed, c.flights)
        action, memory = self.controller.act(self.weights, c.memory, state, c.obs, p)
        action = jnp.where(flying[:, None], jnp.clip(action, -1.0, 1.0), 0.0)
        obs, state2, reward, _, _, info = self.env.step(None, state, action, p)
        log = update_log(c.log, state, state2, reward, info, self.env.limits, self.far_grid)
        up = airborne(state.status)
        late = airborne(state2.status) & (log.flight_steps + _held(state2)
                                          >= self.times.max_flight_steps)
        state2 = state2.replace(status=jnp.where(late, TIMED_OUT, state2.status))
        ended = up & ~airborne(state2.status)
        flights = _record_ends(c.flights, ended, c.slot_flight, state2, log)
        c = c.replace(state=state2, memory=memory, log=log, flights=flights, window=window)
        return self._take_off(c, up, stream, fmem, params, obs)


def _streams(env: AirspaceEnv, controller: Controller, keys: jax.Array, state: AirspaceState,
             params: EnvParams, rate_per_step: jax.Array, times: DemandTimes,
             n_flights: int) -> tuple[Stream, Any]:
    """Every airspace's stream and its flights' controller memory, ``STREAM_BATCH`` at a time."""

    def one(args):
        key, s, rate = args
        stream = draw_stream(key, s, env.limits, params, rate, times.cap_steps, n_flights)
        return stream, flight_memory(controller, s, params, stream.origin, stream.dest)

    return batched_map(one, (keys, state, rate_per_step), STREAM_BATCH)


def fly_demand(limits: EnvLimits, controller: Controller, weights: Any, keys: jax.Array,
               start: AirspaceState, params: EnvParams, rate_per_step: jax.Array,
               times: DemandTimes, n_flights: int) -> DemandFlown:
    """Fly ``controller`` on the streams of airspaces ``start`` (B of them, no UAV in them yet).

    ``keys`` (B, 2): each airspace's stream key (``draw_stream``); ``rate_per_step`` (B,): its
    departures per step; ``params``: shared. Pure: call it under ``jit``.
    """
    engine = _DemandEngine(limits, controller, weights, times)
    stream, fmem = _streams(engine.env, engine.controller, keys, start, params, rate_per_step,
                            times, n_flights)
    c = jax.vmap(engine.start, in_axes=(0, 0, 0, None))(start, stream, fmem, params)
    want = measured(stream, times)

    def cond(carry):
        t, c = carry
        open_ = jnp.any(want & (c.flights.ended_step < 0))
        return (t <= times.horizon_steps) | (open_ & (t < times.cap_steps))

    def body(carry):
        t, c = carry
        c = jax.vmap(engine.step, in_axes=(0, None, 0, 0, None))(c, t, stream, fmem, params)
        return t + 1, c

    t, c = jax.lax.while_loop(cond, body, (jnp.zeros((), jnp.int32), c))
    return DemandFlown(stream=stream, flights=c.flights, window=c.window, state=c.state,
                       log=c.log, steps=t)
