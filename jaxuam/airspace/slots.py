"""Taking off from a stream: due flights leave their origin, first come first served, into free slots.

A flight is **due** from its ``Stream.depart_step`` until it takes off. Each step the first
``DEPARTURE_WINDOW`` due flights (in departure order) are considered; one takes off when

* no flying UAV is within ``LOS_SEPARATION_M`` of its origin, nor will be within
  ``CONFLICT_LOOKAHEAD_S`` flying on at its velocity (a conflict with the UAV at rest on the
  pad, detected as ``evaluation.separation`` detects conflicts: a departure is released only
  when no traffic is about to pass over the pad; 150 m clear alone let 3 of 6 UAV-UAV
  collisions of a test stream happen in the first 6 s of the flight), nor within
  ``LOS_SEPARATION_M`` of the origin of an earlier flight of the window (so the flights of one
  origin leave in their order, at most one per step),
* on a map whose pads sequence (``airspace.pads``), its pad is free (and its take-off then
  occupies it), and
* a UAV slot is **free**: not in the air (``airborne``) before this step nor after it (a slot
  ended at step t is free from step t + 1 on, so the pair log closes its events before a new
  UAV takes the slot).

A flight that may take off but finds no free slot waits (it is not dropped) and is marked
``no_slot``: the sweep reports it as slot overflow. The ``i``-th flight that takes off takes the
``i``-th free slot. Pure; one airspace.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxuam.airspace import pads
from jaxuam.airspace.state import FLYING, HOLDING, PAD_UAV_FIELDS, AirspaceState
from jaxuam.airspace.stream import Stream
from jaxuam.config import LOS_SEPARATION_M, FixedScene

DEPARTURE_WINDOW = 16
"""Due flights considered per step: at the sweep's highest demand about one flight is due per
step, so 16 leaves room for flights held at a busy origin without holding those behind them."""


@struct.dataclass
class Takeoffs:
    """What ``take_off`` did this step.

    Attributes:
        state: the airspace with the new flights in their slots (at their origins, at rest).
        slot_flight: (U,) the stream index of the flight in each slot (-1: none yet).
        new: (U,) bool, slots that took a new flight this step.
        taken: (F,) bool, flights that took off this step.
        no_slot: (F,) bool, due flights that could take off but found no free slot.
    """

    state: AirspaceState
    slot_flight: jax.Array
    new: jax.Array
    taken: jax.Array
    no_slot: jax.Array


def _clear_origins(origin: jax.Array, state: AirspaceState, ok: jax.Array) -> jax.Array:
    """(K,) bool: which of the candidates ``ok`` (K,) at ``origin`` (K, 2) m may take off."""
    e = origin[:, None, :] - origin[None, :, :]
    k = origin.shape[0]
    earlier = jnp.tril(jnp.ones((k, k), bool), k=-1)  # [i, j]: j before i
    near_earlier = jnp.any(earlier & ok[None, :] & (jnp.sum(e * e, -1) < LOS_SEPARATION_M**2),
                           axis=-1)
    return ok & pads.point_clear(origin, state) & ~near_earlier


def airborne(status: jax.Array) -> jax.Array:
    """(U,) bool: UAVs in the air, flying or holding (their slots are taken)."""
    return (status == FLYING) | (status == HOLDING)


def take_off(state: AirspaceState, flying_before: jax.Array, slot_flight: jax.Array,
             stream: Stream, departed: jax.Array, scene: FixedScene | None = None,
             dt_s=1.0) -> Takeoffs:
    """The due flights that take off after a step into ``state`` (module docstring).

    ``flying_before`` (U,): the slots in the air (``airborne``) at the start of the step;
    ``departed`` (F,): the flights that took off before. Where ``state`` has pads (``scene``'s,
    ``airspace.pads``), a flight also needs its pad free and occupies it (``dt_s``: the step, s).
    """
    n_flights = stream.depart_step.shape[0]
    due = stream.placed & ~departed & (stream.depart_step <= state.time)
    (idx,) = jnp.nonzero(due, size=DEPARTURE_WINDOW, fill_value=n_flights)
    valid = idx < n_flights
    at = jnp.minimum(idx, n_flights - 1)
    if state.pads is not None:
        ports = pads.port_points(scene)
        free_pad = pads.free_for_takeoff(state.pads, state.status,
                                         pads.port_of(state.dest, ports), state.time)
        valid = valid & free_pad[pads.port_of(stream.origin[at], ports)]
    go = _clear_origins(stream.origin[at], state, valid)
    free = ~flying_before & ~airborne(state.status)
    rank = jnp.cumsum(go) - 1  # the order of each flight that may go
    n_free = jnp.sum(free)
    goes = go & (rank < n_free)
    free_slots = jnp.nonzero(free, size=free.shape[0], fill_value=free.shape[0])[0]
    slot = jnp.where(goes, free_slots[jnp.clip(rank, 0, free.shape[0] - 1)], free.shape[0])
    flight = jnp.full(free.shape, -1, jnp.int32).at[slot].set(idx.astype(jnp.int32), mode="drop")
    new = flight >= 0
    f = jnp.maximum(flight, 0)
    origin, dest = stream.origin[f], stream.dest[f]
    new2 = new[:, None]
    state = state.replace(
        pos=jnp.where(new2, origin, state.pos), vel=jnp.where(new2, 0.0, state.vel),
        origin=jnp.where(new2, origin, state.origin), dest=jnp.where(new2, dest, state.dest),
        status=jnp.where(new, FLYING, state.status).astype(jnp.int32),
    )
    if state.pads is not None:
        fresh = pads.empty_pads(ports.shape[0], new.shape[0])
        kept = state.pads.replace(**{f: jnp.where(new, getattr(fresh, f), getattr(state.pads, f))
                                     for f in PAD_UAV_FIELDS})
        state = state.replace(pads=pads.took_off(kept, new, pads.port_of(state.origin, ports),
                                                 state.time, dt_s))
    drop = jnp.where(goes, idx, n_flights)
    taken = jnp.zeros((n_flights,), bool).at[drop].set(True, mode="drop")
    waits = jnp.where(go & ~goes, idx, n_flights)
    no_slot = jnp.zeros((n_flights,), bool).at[waits].set(True, mode="drop")
    return Takeoffs(state, jnp.where(new, flight, slot_flight), new, taken, no_slot)
