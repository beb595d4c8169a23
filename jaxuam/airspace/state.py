"""The airspace state pytree and the per-UAV status codes."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

# Per-UAV status (docs/design.md, "Per-UAV status"). A UAV starts FLYING (on a map, WAITING at its
# vertiport until it may depart: ``airspace.departures``); its first event moves it to one end state
# for good. Slots beyond the airspace's UAV count are ABSENT. On a map with sequenced pads a UAV
# HOLDING at its destination's approach fix waits there to land (``airspace.pads``).
FLYING = 0
ARRIVED = 1
COLLIDED = 2
ENTERED_PPZ = 3
EXITED = 4
TIMED_OUT = 5
ABSENT = 6
WAITING = 7
HOLDING = 8
STATUS_NAMES = ("flying", "arrived", "collided", "entered_ppz", "exited", "timed_out", "absent",
                "waiting", "holding")
END_STATES = (ARRIVED, COLLIDED, ENTERED_PPZ, EXITED, TIMED_OUT)


@struct.dataclass
class AirspaceState:
    """One airspace. Shapes use the static maxima: U UAVs, S static, D dynamic obstacles, P PPZs.

    Positions are metres in the airspace frame ([0, width] x [0, height], ``EnvLimits.extent_m``),
    velocities m/s.

    Attributes:
        time: steps taken since reset (int32 scalar).
        pos, vel: (U, 2) UAV positions (m) and velocities (m/s).
        origin, dest: (U, 2) UAV origins and destinations (m).
        status: (U,) int32 status code (``FLYING`` ... ``ABSENT``).
        static_pos: (S, 2) static-obstacle positions (m); ``static_active`` (S,) bool;
            ``static_radius_m`` (S,) their safety radii (m; ``Physics.obstacle_safety_m`` unless
            a map says otherwise).
        dyn_center: (D, 2) midpoint of each dynamic obstacle's path (m).
        dyn_axis: (D, 2) unit vector of the path (perpendicular to the owner UAV's trip).
        dyn_half_path: (D,) half-length of the path (m).
        dyn_speed: (D,) speed along the path (m/s).
        dyn_offset: (D,) signed position along the axis from the centre (m).
        dyn_dir: (D,) +1 or -1, the current direction of travel along the axis.
        dyn_active: (D,) bool.
        ppz_pos: (P, 2) PPZ centres (m); ``ppz_active`` (P,) bool; ``ppz_radius_m`` (P,) their
            safety radii (m; ``Physics.ppz_safety_m`` unless a map says otherwise).
        pads: on a map with sequenced pads its ``airspace.pads.Pads``, else ``None``.
    """

    time: jax.Array
    pos: jax.Array
    vel: jax.Array
    origin: jax.Array
    dest: jax.Array
    status: jax.Array
    static_pos: jax.Array
    static_active: jax.Array
    static_radius_m: jax.Array
    dyn_center: jax.Array
    dyn_axis: jax.Array
    dyn_half_path: jax.Array
    dyn_speed: jax.Array
    dyn_offset: jax.Array
    dyn_dir: jax.Array
    dyn_active: jax.Array
    ppz_pos: jax.Array
    ppz_active: jax.Array
    ppz_radius_m: jax.Array
    pads: Any = None

    @property
    def dyn_pos(self) -> jax.Array:
        """(D, 2) current dynamic-obstacle positions, metres."""
        return self.dyn_center + self.dyn_offset[..., None] * self.dyn_axis

    @property
    def dyn_vel(self) -> jax.Array:
        """(D, 2) current dynamic-obstacle velocities, m/s (the direction of the next step)."""
        return (self.dyn_dir * self.dyn_speed)[..., None] * self.dyn_axis

    @property
    def flying(self) -> jax.Array:
        """(U,) bool: UAVs still in flight."""
        return self.status == FLYING

    @property
    def active(self) -> jax.Array:
        """(U,) bool: UAV slots in use in this airspace (not ``ABSENT``)."""
        return self.status != ABSENT

    @property
    def in_play(self) -> jax.Array:
        """(U,) bool: UAVs flying, holding or waiting to depart (the episode is not over for them)."""
        return (self.status == FLYING) | (self.status == WAITING) | (self.status == HOLDING)

    @property
    def done(self) -> jax.Array:
        """Scalar bool: no UAV of this airspace is flying or waiting any more."""
        return ~jnp.any(self.in_play, axis=-1)


UAV_FIELDS = ("pos", "vel", "origin", "dest", "status")
"""The fields of ``AirspaceState`` with a UAV axis (first); every other field is per airspace or
per obstacle."""


PAD_UAV_FIELDS = ("hold_since", "cleared", "held_steps", "takeoff_step")
"""The fields of ``airspace.pads.Pads`` with a UAV axis (the pads' own are per vertiport)."""


def take_uavs(state: AirspaceState, idx: jax.Array) -> AirspaceState:
    """``state`` with only the UAV slots ``idx`` (u,), in that order (one airspace)."""
    pads = state.pads
    if pads is not None:
        pads = pads.replace(**{f: getattr(pads, f)[idx] for f in PAD_UAV_FIELDS})
    return state.replace(pads=pads, **{f: getattr(state, f)[idx] for f in UAV_FIELDS})


def put_uavs(full: AirspaceState, idx: jax.Array, small: AirspaceState) -> AirspaceState:
    """``small`` (``take_uavs(full, idx)`` stepped on) with ``full``'s other UAV slots put back.

    The slots not in ``idx`` keep their values in ``full``.
    """
    pads = small.pads
    if pads is not None:
        pads = pads.replace(**{f: getattr(full.pads, f).at[idx].set(getattr(pads, f))
                               for f in PAD_UAV_FIELDS})
    return small.replace(pads=pads, **{f: getattr(full, f).at[idx].set(getattr(small, f))
                                       for f in UAV_FIELDS})
