"""Taking off from a stream: due flights leave their origin, first come first served, into free slots.

A flight is **due** from its ``Stream.depart_step`` until it takes off. Each step some of
them are **considered**, in departure order: on a map, the first due flight of each vertiport
(so a vertiport whose pad or sky is busy holds only its own flights); on a random airspace, whose
origins are all different, the first ``DEPARTURE_WINDOW`` due flights (a due flight beyond them
is marked ``beyond_window`` that step, and the sweep reports it). One considered flight takes
off when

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

DEPARTURE_WINDOW = 64
"""Due flights considered per step on a random airspace. At the default sweep's highest demand
(4,000 flights per hour per 100 km²) about one flight is due per second and a departure waits
49 s on average for traffic over its pad, so some 50 flights are due at once (Little's law); a
flight beyond the window waits although its own pad may be clear, and is counted
(``beyond_window``)."""


@struct.dataclass
class Takeoffs:
    """What ``take_off`` did this step.

    Attributes:
        state: the airspace with the new flights in their slots (at their origins, at rest).
        slot_flight: (U,) the stream index of the flight in each slot (-1: none yet).
        new: (U,) bool, slots that took a new flight this step.
        taken: (F,) bool, flights that took off this step.
        no_slot: (F,) bool, due flights that could take off but found no free slot.
        beyond_window: (F,) bool, due flights not considered this step (random airspaces only:
            more than ``DEPARTURE_WINDOW`` were due).
    """

    state: AirspaceState
    slot_flight: jax.Array
    new: jax.Array
    taken: jax.Array
    no_slot: jax.Array
    beyond_window: jax.Array


def _clear_origins(origin: jax.Array, state: AirspaceState, ok: jax.Array) -> jax.Array:
    """(K,) bool: which of the candidates ``ok`` (K,) at ``origin`` (K, 2) m may take off."""
    e = origin[:, None, :] - origin[None, :, :]
    k = origin.shape[0]
    earlier = jnp.tril(jnp.ones((k, k), bool), k=-1)  # [i, j]: j before i
    near_earlier = jnp.any(earlier & ok[None, :] & (jnp.sum(e * e, -1) < LOS_SEPARATION_M**2),
                           axis=-1)
    return ok & pads.point_clear(origin, state) & ~near_earlier


def _considered(due: jax.Array, stream: Stream, scene: FixedScene | None) -> jax.Array:
    """(K,) int: the due flights considered this step (module docstring), in departure order.

    Stream indices; ``F`` (the stream's length) fills the places of the missing ones.
    """
    n_flights = due.shape[0]
    if scene is None:
        return jnp.nonzero(due, size=DEPARTURE_WINDOW, fill_value=n_flights)[0]
    ports = pads.port_points(scene)
    n_ports = ports.shape[0]
    port = jnp.where(due, pads.port_of(stream.origin, ports), n_ports)  # flights leave from ports
    order = jnp.where(due, jnp.arange(n_flights, dtype=jnp.int32), n_flights)
    first = jnp.full((n_ports,), n_flights, jnp.int32).at[port].min(order, mode="drop")
    return jnp.sort(first)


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
    idx = _considered(due, stream, scene)
    valid = idx < n_flights
    at = jnp.minimum(idx, n_flights - 1)
    ports = None if scene is None else pads.port_points(scene)
    if state.pads is not None:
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
    seen = jnp.zeros((n_flights,), bool).at[idx].set(True, mode="drop")
    return Takeoffs(state, jnp.where(new, flight, slot_flight), new, taken, no_slot,
                    due & ~seen if scene is None else jnp.zeros_like(due))
