"""Departures from a map's vertiports: a waiting UAV leaves once its vertiport is clear.

On a map several UAVs share a vertiport. They wait there (status ``WAITING``: on the ground, no
obstacle to anyone, not sensed) and leave in slot order: the first waiting UAV of a vertiport
becomes ``FLYING`` when no flying UAV is within ``LOS_SEPARATION_M`` of it, so no two UAVs leave
one vertiport closer than the separation distance. At most one UAV leaves a vertiport per step.
Applied when the airspace is drawn and after every step's events (``AirspaceEnv.step``).
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxuam.airspace.state import FLYING, WAITING, AirspaceState
from jaxuam.config import LOS_SEPARATION_M


def release(state: AirspaceState) -> AirspaceState:
    """``state`` with each vertiport's first waiting UAV flying, where its vertiport is clear."""
    waiting = state.status == WAITING
    flying = state.status == FLYING
    n = waiting.shape[0]
    same_port = jnp.all(state.origin[:, None, :] == state.origin[None, :, :], axis=-1)  # (U, U)
    earlier = jnp.tril(jnp.ones((n, n), bool), k=-1)  # [i, j]: j < i
    queued_before = jnp.any(same_port & earlier & waiting[None, :], axis=-1)
    d = state.origin[:, None, :] - state.pos[None, :, :]
    near = jnp.any(flying[None, :] & (jnp.sum(d * d, axis=-1) < LOS_SEPARATION_M**2), axis=-1)
    leaves = waiting & ~queued_before & ~near
    return state.replace(status=jnp.where(leaves, FLYING, state.status).astype(jnp.int32))

