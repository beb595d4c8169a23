"""Departures from a map's vertiports: a waiting UAV leaves once its vertiport is clear.

On a map several UAVs share a vertiport. They wait there (status ``WAITING``: on the ground, no
obstacle to anyone, not sensed) and leave in slot order: the first waiting UAV of a vertiport
becomes ``FLYING`` when no flying UAV is within ``LOS_SEPARATION_M`` of it, so no two UAVs leave
one vertiport closer than the separation distance. At most one UAV leaves a vertiport per step.
On a map whose pads sequence (``FixedScene.sequenced``, ``airspace.pads``) it also needs its pad
free (no landing or take-off on it, no UAV cleared to it or holding for it) and no traffic about
to pass over it (``pads.point_clear``); its take-off then occupies the pad. Applied when the
airspace is drawn and after every step's events (``AirspaceEnv.step``).
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxuam.airspace import pads
from jaxuam.airspace.state import FLYING, WAITING, AirspaceState
from jaxuam.config import LOS_SEPARATION_M, FixedScene


def release(state: AirspaceState, scene: FixedScene | None = None, dt_s=1.0) -> AirspaceState:
    """``state`` with each vertiport's first waiting UAV flying, where its vertiport is clear.

    ``scene`` and ``dt_s`` (the time step, s) are needed where the state has pads.
    """
    waiting = state.status == WAITING
    flying = state.status == FLYING
    n = waiting.shape[0]
    same_port = jnp.all(state.origin[:, None, :] == state.origin[None, :, :], axis=-1)  # (U, U)
    earlier = jnp.tril(jnp.ones((n, n), bool), k=-1)  # [i, j]: j < i
    queued_before = jnp.any(same_port & earlier & waiting[None, :], axis=-1)
    if state.pads is None:
        d = state.origin[:, None, :] - state.pos[None, :, :]
        near = jnp.any(flying[None, :] & (jnp.sum(d * d, axis=-1) < LOS_SEPARATION_M**2), axis=-1)
        leaves = waiting & ~queued_before & ~near
        return state.replace(status=jnp.where(leaves, FLYING, state.status).astype(jnp.int32))
    ports = pads.port_points(scene)
    origin_port = pads.port_of(state.origin, ports)
    free = pads.free_for_takeoff(state.pads, state.status, pads.port_of(state.dest, ports),
                                 state.time)
    leaves = waiting & ~queued_before & free[origin_port] & pads.point_clear(state.origin, state)
    return state.replace(status=jnp.where(leaves, FLYING, state.status).astype(jnp.int32),
                         pads=pads.took_off(state.pads, leaves, origin_port, state.time, dt_s))

