"""Vertiports that sequence: one pad each, arrivals held at an approach fix, first come first served.

On a map whose scene has ``sequenced`` pads (``FixedScene.sequenced``), each vertiport is one pad
that serves one operation at a time:

* **Landing.** A flying UAV that comes within ``APPROACH_RADIUS_M`` of its destination asks to
  land. It is cleared if its pad is free (no landing or take-off occupies it, no UAV is cleared
  to it) and no UAV holds for it; it then flies on to the pad, which stays reserved for it until
  it lands, and is occupied ``LANDING_S`` after it has. Otherwise it **holds**: status
  ``HOLDING``, hovering at its approach fix, the point where it reached the approach ring, in
  the vertiport's holding stack above the traffic layer (stacked at different heights, as an
  airport's holding stack is separated vertically; out of the 2D layer, a holding UAV is neither
  sensed by nor an obstacle to the traffic, and does not move). When the pad is free, the
  holder that began first (first come, first served; ties by slot) is cleared and flies on from
  its fix, at rest, once the fix is clear of traffic (the departure rule of
  ``slots._clear_origins``: nothing within 150 m of it now or within the conflict look-ahead).
* **Take-off.** A departure (``departures.release``, ``slots.take_off``) leaves a pad only when
  it is free and no UAV holds for it (airborne arrivals go first: a UAV on the ground can wait),
  and occupies it ``TAKEOFF_S``.

A holding UAV still counts against its time-out; one still holding then ends ``TIMED_OUT``.
``Pads.held_steps`` counts every UAV's steps in the stack, ``takeoff_step`` when it took off.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxuam.airspace.geometry import norm
from jaxuam.airspace.state import ARRIVED, END_STATES, FLYING, HOLDING, AirspaceState
from jaxuam.config import CONFLICT_LOOKAHEAD_S, LOS_SEPARATION_M, FixedScene

APPROACH_RADIUS_M = 400.0
"""The approach ring around a pad, metres: a fix on it is outside the pad's 150 m separation zone
with a 250 m margin, and beyond the 100 m arrival radius, so a cleared UAV flies a final leg of
300 m from its fix (14 s from rest at 0.3 g)."""

LANDING_S = 30.0
"""Seconds a pad stays occupied after a landing: touch-down from the hover and taxi off the pad
(vertiport capacity studies, e.g. Vascik and Hansman's vertiport capacity envelopes, model each
pad operation as an occupancy of tens of seconds; the final leg's own ~14 s comes on top)."""

TAKEOFF_S = 20.0
"""Seconds a pad stays occupied by a take-off: lift-off and climb out of the pad's zone."""


@struct.dataclass
class Pads:
    """The pads of one airspace: V vertiports, U UAV slots.

    Attributes:
        busy_until: (V,) int32, the step until which a landing or take-off occupies the pad.
        inbound: (V,) int32, the UAV slot cleared to land on it (-1: none).
        hold_since: (U,) int32, the step the UAV began holding (-1: not holding).
        cleared: (U,) bool, the UAV is cleared to land (it does not hold again).
        held_steps: (U,) int32, steps the UAV has spent holding.
        takeoff_step: (U,) int32, the step it took off (-1: not yet).
    """

    busy_until: jax.Array
    inbound: jax.Array
    hold_since: jax.Array
    cleared: jax.Array
    held_steps: jax.Array
    takeoff_step: jax.Array


def empty_pads(n_ports: int, n_uavs: int) -> Pads:
    """Free pads and UAVs that have neither held nor taken off."""
    minus = jnp.full((n_uavs,), -1, jnp.int32)
    return Pads(busy_until=jnp.zeros((n_ports,), jnp.int32),
                inbound=jnp.full((n_ports,), -1, jnp.int32), hold_since=minus,
                cleared=jnp.zeros((n_uavs,), bool), held_steps=jnp.zeros((n_uavs,), jnp.int32),
                takeoff_step=minus)


def port_points(scene: FixedScene) -> jax.Array:
    """(V, 2) the scene's vertiports, metres."""
    return jnp.asarray(np.asarray(scene.vertiports, np.float32).reshape(-1, 2))


def port_of(points: jax.Array, ports: jax.Array) -> jax.Array:
    """(...,) int32: the vertiport nearest each of ``points`` (..., 2) m (its own, on a map)."""
    d = norm(points[..., None, :] - ports)
    return jnp.argmin(d, axis=-1).astype(jnp.int32)


def _steps(seconds: float, dt_s) -> jax.Array:
    return jnp.ceil(seconds / dt_s).astype(jnp.int32)


def point_clear(points: jax.Array, state: AirspaceState) -> jax.Array:
    """(K,) bool: no flying UAV is within 150 m of ``points`` (K, 2) m, now or within the look-ahead.

    Each UAV flies on at its velocity; the point is at rest (a pad, a fix).
    """
    flying = state.status == FLYING
    r = state.pos[None, :, :] - points[:, None, :]
    v = state.vel[None, :, :]
    v2 = jnp.sum(v * v, -1)
    t_cpa = jnp.clip(-jnp.sum(r * v, -1) / jnp.maximum(v2, 1e-9), 0.0, CONFLICT_LOOKAHEAD_S)
    c = r + v * t_cpa[..., None]
    return ~jnp.any(flying[None, :] & (jnp.sum(c * c, -1) < LOS_SEPARATION_M**2), axis=-1)


def holders_at(pads: Pads, status: jax.Array, dest_port: jax.Array, n_ports: int) -> jax.Array:
    """(V,) bool: some UAV holds for each pad."""
    holding = status == HOLDING
    return jnp.zeros((n_ports,), bool).at[jnp.where(holding, dest_port, n_ports)].set(
        True, mode="drop")


def free_for_takeoff(pads: Pads, status: jax.Array, dest_port: jax.Array,
                     time: jax.Array) -> jax.Array:
    """(V,) bool: a departure may use each pad now (free, no UAV cleared to it or holding for it)."""
    n_ports = pads.busy_until.shape[0]
    return ((pads.busy_until <= time) & (pads.inbound < 0)
            & ~holders_at(pads, status, dest_port, n_ports))


def took_off(pads: Pads, leaves: jax.Array, origin_port: jax.Array, time: jax.Array,
             dt_s) -> Pads:
    """``pads`` after the UAVs ``leaves`` (U,) took off from their ``origin_port`` at ``time``."""
    n_ports = pads.busy_until.shape[0]
    at = jnp.where(leaves, origin_port, n_ports)
    return pads.replace(
        busy_until=pads.busy_until.at[at].set(time + _steps(TAKEOFF_S, dt_s), mode="drop"),
        takeoff_step=jnp.where(leaves, time, pads.takeoff_step))


def _landed(state: AirspaceState, dest_port: jax.Array, dt_s) -> Pads:
    """The pads after this step's landings and the ends of cleared UAVs that did not land."""
    pads, n_ports, t = state.pads, state.pads.busy_until.shape[0], state.time
    ended = pads.cleared & jnp.isin(state.status, jnp.asarray(END_STATES))
    landed = ended & (state.status == ARRIVED)
    busy = pads.busy_until.at[jnp.where(landed, dest_port, n_ports)].set(
        t + _steps(LANDING_S, dt_s), mode="drop")
    freed = jnp.zeros((n_ports,), bool).at[jnp.where(ended, dest_port, n_ports)].set(
        True, mode="drop")
    return pads.replace(busy_until=busy, inbound=jnp.where(freed, -1, pads.inbound),
                        cleared=pads.cleared & ~ended)


def _first_per_port(want: jax.Array, rank: jax.Array, port: jax.Array, n_ports: int) -> jax.Array:
    """(U,) bool: for each port, the UAV of ``want`` with the smallest ``rank`` (unique ints)."""
    big = jnp.iinfo(jnp.int32).max
    best = jnp.full((n_ports,), big, jnp.int32).at[jnp.where(want, port, n_ports)].min(
        jnp.where(want, rank, big), mode="drop")
    return want & (rank == best[port])


def sequence(state: AirspaceState, ports: jax.Array, dt_s) -> AirspaceState:
    """``state`` after a step's events (at its end, ``state.time``) with its pads sequenced.

    Landings occupy their pads; the first holder of each free pad whose fix is clear is cleared;
    a UAV reaching the approach ring is cleared if its pad is free and nobody holds for it, else
    it holds (module docstring). Pure; one airspace.
    """
    n_ports, n = ports.shape[0], state.status.shape[0]
    dest_port = port_of(state.dest, ports)
    pads = _landed(state, dest_port, dt_s)
    t, status = state.time, state.status
    holding = status == HOLDING
    pads = pads.replace(held_steps=pads.held_steps + holding.astype(jnp.int32))
    slot = jnp.arange(n, dtype=jnp.int32)
    free = (pads.busy_until <= t) & (pads.inbound < 0)
    # Holders, first come first served: the first holder of a free pad goes once its fix is clear.
    first = _first_per_port(holding, pads.hold_since * n + slot, dest_port, n_ports)
    resume = first & free[dest_port] & point_clear(state.pos, state)
    # Newcomers on the ring: the first (by slot) of a free pad nobody else holds for is cleared.
    flying = status == FLYING
    ring = flying & ~pads.cleared & (norm(state.pos - state.dest) <= APPROACH_RADIUS_M)
    queue = holders_at(pads, jnp.where(resume, FLYING, status), dest_port, n_ports)
    open_ = free & ~queue & ~jnp.zeros((n_ports,), bool).at[
        jnp.where(resume, dest_port, n_ports)].set(True, mode="drop")
    direct = _first_per_port(ring & open_[dest_port], slot, dest_port, n_ports)
    holds = ring & ~direct
    cleared_now = resume | direct
    inbound = pads.inbound.at[jnp.where(cleared_now, dest_port, n_ports)].set(slot, mode="drop")
    pads = pads.replace(inbound=inbound, cleared=pads.cleared | cleared_now,
                        hold_since=jnp.where(resume, -1, jnp.where(holds, t, pads.hold_since)))
    status = jnp.where(resume, FLYING, jnp.where(holds, HOLDING, status)).astype(jnp.int32)
    vel = jnp.where((resume | holds)[:, None], 0.0, state.vel)
    return state.replace(status=status, vel=vel, pads=pads)
