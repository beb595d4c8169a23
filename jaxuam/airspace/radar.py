"""The radar observation: the K nearest obstacles and UAVs and the K nearest PPZs, in the UAV's frame.

The paper's observation shows one obstacle and one PPZ, without velocities; its conclusion names "a
more powerful radar" as future work. This is that radar, as the values of the ``"radar"`` layout
(``RADAR_LAYOUT`` at the end registers it; ``docs/design.md``, "Observation layouts").

**Frame.** Every vector is turned into the UAV's *destination frame*: x along the unit vector from
the UAV to its destination, y 90 degrees to its left (a UAV on its destination reads the world
frame). A manoeuvre then looks the same wherever and whichever way the trip runs. A policy that
reads this layout also acts in this frame: its action ``(a_x, a_y)`` accelerates along and to the
left of the trip, and ``action_to_world`` turns it into the world-frame action the environment
steps with (the observation does not tell the world's orientation, so no policy could steer in the
world frame from it).

**Own values** (5): distance to the destination / ``position_scale_m``; own velocity / ``max_speed_mps``
(2); the nearest border of the airspace as unit vector * closeness (2), closeness
``clip(1 - gap / obstacle_range_m, 0, 1)`` with ``gap`` the distance to that border.

**Obstacle slots** (``k_obstacles`` x 7), nearest first, over static and dynamic obstacles and the
other flying UAVs whose 50 m safety zone is within ``radar_range_m``:
``[rel_x, rel_y] / (radar_range_m + obstacle_safety_m)`` (entity minus UAV), ``[rel_vx, rel_vy] /
(2 max_speed_mps)`` (entity velocity minus own), closeness ``clip(1 - gap / radar_range_m, 0, 1)``
with ``gap = distance - obstacle_safety_m``, ``is_uav`` (1 for another UAV, else 0), ``present``
(1). **PPZ slots** (``k_ppz`` x 4), nearest boundary first, over active PPZs whose boundary is within
``ppz_range_m``: ``[rel_x, rel_y] / (ppz_range_m + ppz_safety_m)`` of the centre, closeness by the
boundary gap over ``ppz_range_m``, ``present``. **Empty slots** (fewer entities in range than
slots) read all zeros, ``present`` included. Ties in distance go to the lower entity index
(static, then dynamic, then UAVs, each in slot order), on dense pairs and neighbour grids
alike. On a map, an obstacle or PPZ of another radius than the model's is sensed as one of the
model's radius with the same nearest edge (``geometry.as_model_zone``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxuam.airspace import neighbours as nb
from jaxuam.airspace.geometry import as_model_zone, unit
from jaxuam.airspace.sensing import obstacle_positions, obstacle_velocities, zone_growth
from jaxuam.airspace.state import AirspaceState
from jaxuam.layouts import ObsField, ObsLayout, SlotSet, register_layout

OBSTACLE_VALUES = ("rel_x", "rel_y", "rel_vx", "rel_vy", "closeness", "is_uav", "present")
"""The values of one obstacle slot, in order."""

PPZ_VALUES = ("rel_x", "rel_y", "closeness", "present")
"""The values of one PPZ slot, in order."""

OBSTACLE_SLOT_WIDTH = len(OBSTACLE_VALUES)
PPZ_SLOT_WIDTH = len(PPZ_VALUES)

def frame_of(pos: jax.Array, dest: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(U,) cosine and sine of the angle from the world x axis to ``dest`` from ``pos`` (U, 2)."""
    e = unit(dest - pos)
    on_dest = (e[:, 0] == 0.0) & (e[:, 1] == 0.0)
    return jnp.where(on_dest, 1.0, e[:, 0]), e[:, 1]


def destination_frame(state: AirspaceState) -> tuple[jax.Array, jax.Array]:
    """(U,) cosine and sine of the angle from the world x axis to each UAV's destination."""
    return frame_of(state.pos, state.dest)


def turn(x: jax.Array, y: jax.Array, c: jax.Array, s: jax.Array) -> tuple[jax.Array, jax.Array]:
    """World-frame components (U, ...) in the destination frame of each UAV (c, s: (U,))."""
    c, s = c.reshape(c.shape + (1,) * (x.ndim - 1)), s.reshape(s.shape + (1,) * (x.ndim - 1))
    return c * x + s * y, -s * x + c * y


def action_to_world(state: AirspaceState, action: jax.Array) -> jax.Array:
    """(U, 2) actions in each UAV's destination frame turned into the world frame.

    The inverse of the turn the observation applies; the environment then clips each world axis
    to [-1, 1] (+-0.3 g), as for any controller.
    """
    c, s = destination_frame(state)
    return jnp.stack(turn(action[:, 0], action[:, 1], c, -s), axis=-1)  # turn back by the angle


def action_from_world(state: AirspaceState, action: jax.Array) -> jax.Array:
    """(U, 2) world-frame actions turned into each UAV's destination frame.

    ``action_to_world``'s inverse; not clipped: a turned corner of the [-1, 1] box may lie
    outside it.
    """
    c, s = destination_frame(state)
    return jnp.stack(turn(action[:, 0], action[:, 1], c, s), axis=-1)


def _own(state: AirspaceState, params, extent_m: tuple[float, float], c: jax.Array,
         s: jax.Array) -> jax.Array:
    """(U, 5) own values: destination distance, velocity, nearest border."""
    ph, se = params.physics, params.sensing
    d = state.dest - state.pos
    dest_dist = jnp.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2) / se.position_scale_m
    vx, vy = turn(state.vel[:, 0] / ph.max_speed_mps, state.vel[:, 1] / ph.max_speed_mps, c, s)
    # Gaps to the west, east, south and north borders and the unit vector toward each.
    x, y = state.pos[:, 0], state.pos[:, 1]
    gaps = jnp.stack([x, extent_m[0] - x, y, extent_m[1] - y], axis=-1)
    toward = jnp.array([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
    nearest = jnp.argmin(gaps, axis=-1)
    gap = jnp.min(gaps, axis=-1)
    closeness = jnp.clip(1.0 - gap / se.obstacle_range_m, 0.0, 1.0)
    ex, ey = turn(toward[nearest, 0], toward[nearest, 1], c, s)
    return jnp.stack([dest_dist, vx, vy, ex * closeness, ey * closeness], axis=-1)


class Picked(NamedTuple):
    """The entities one radar slot set shows, (U, k) each, nearest first.

    ``rx, ry``: entity minus UAV position, world frame, metres (a map's zone as the model's
    zone with the same nearest edge); ``wx, wy``: entity minus UAV velocity, m/s; ``is_uav``:
    float 1 for another UAV; ``entity``: int index into ``sensing.obstacle_positions`` (obstacle
    slots) or into the PPZs; ``real``: the slot holds an entity.
    """

    rx: jax.Array
    ry: jax.Array
    wx: jax.Array
    wy: jax.Array
    is_uav: jax.Array
    entity: jax.Array
    real: jax.Array


def _k_nearest(d2: jax.Array, k: int, entity: jax.Array | None = None,
               ) -> tuple[jax.Array, jax.Array]:
    """Columns (U, k) of the ``k`` smallest finite ``d2`` (U, E) per row and whether each is real.

    Ties go to the lower entity index: the lower column when ``entity`` is ``None`` (columns in
    entity order, dense pairs), else the lower ``entity`` (U, E) (neighbour-grid candidates,
    which come in cell order).
    """
    n_ent = d2.shape[1]
    if n_ent < k:
        pad = ((0, 0), (0, k - n_ent))
        d2 = jnp.pad(d2, pad, constant_values=jnp.inf)
        if entity is not None:
            entity = jnp.pad(entity, pad, constant_values=jnp.iinfo(jnp.int32).max)
    neg, col = jax.lax.top_k(-d2, k)  # ties: the lower column first
    if entity is not None:
        col = _ties_by_entity(d2, entity, -neg, col)
        neg = -jnp.take_along_axis(d2, col, axis=1)
    return jnp.minimum(col, max(n_ent - 1, 0)), jnp.isfinite(neg)


def _ties_by_entity(d2: jax.Array, entity: jax.Array, near_d2: jax.Array,
                    col: jax.Array) -> jax.Array:
    """``top_k``'s columns ``col`` (U, k) made to break ties by ``entity``, not by column.

    Every entity nearer than the k-th distance is among ``col``; of those at exactly the k-th
    distance, the lowest entities are taken; then the k are ordered by (distance, entity).
    """
    k = col.shape[1]
    kth = near_d2[:, k - 1:k]
    big = jnp.iinfo(jnp.int32).max
    nearer_d2 = jnp.where(near_d2 < kth, near_d2, jnp.inf)
    tie_entity = jnp.where(d2 == kth, entity, big)
    _, tie_col = jax.lax.top_k(-tie_entity, k)  # the k lowest entities at the k-th distance
    tie_d2 = jnp.where(jnp.take_along_axis(tie_entity, tie_col, axis=1) < big, kth, jnp.inf)
    keys_d2 = jnp.concatenate([nearer_d2, tie_d2], axis=1)
    keys_ent = jnp.concatenate([jnp.take_along_axis(entity, col, axis=1),
                                jnp.take_along_axis(entity, tie_col, axis=1)], axis=1)
    cols = jnp.concatenate([col, tie_col], axis=1)
    _, _, ordered = jax.lax.sort((keys_d2, keys_ent, cols), dimension=1, num_keys=2)
    return ordered[:, :k]


def _gather(values: jax.Array, idx: jax.Array) -> jax.Array:
    """``values`` (U, E) at ``idx`` (U, k) per row (0 when there are no entities)."""
    if values.shape[1] == 0:
        return jnp.zeros(idx.shape, values.dtype)
    return jnp.take_along_axis(values, idx, axis=1)


def _pick(rx, ry, wx, wy, is_uav, seen, entity, k, tie_entity=None) -> Picked:
    """The ``k`` nearest seen entities of relative (U, E) world components (``Picked``)."""
    d2 = jnp.where(seen, rx * rx + ry * ry, jnp.inf)
    idx, real = _k_nearest(d2, k, tie_entity)
    uav = jnp.broadcast_to(is_uav, rx.shape).astype(rx.dtype)
    ent = jnp.broadcast_to(entity, rx.shape)
    return Picked(*(_gather(v, idx) for v in (rx, ry, wx, wy, uav, ent)), real)


def _slots(p: Picked, c, s, pos_scale, vel_scale, safety, range_m) -> jax.Array:
    """(U, k, 7) slot values of the picked entities (module docstring)."""
    px, py = turn(p.rx, p.ry, c, s)
    vx, vy = turn(p.wx, p.wy, c, s)
    gap = jnp.sqrt(p.rx * p.rx + p.ry * p.ry) - safety
    closeness = jnp.clip(1.0 - gap / range_m, 0.0, 1.0)
    slot = jnp.stack([px / pos_scale, py / pos_scale, vx / vel_scale, vy / vel_scale, closeness,
                      p.is_uav, jnp.ones_like(px)], axis=-1)
    return jnp.where(p.real[..., None], slot, 0.0)


def pick_obstacles(state: AirspaceState, params, limits, k: int,
                   near: nb.Candidates | None = None) -> Picked:
    """The ``k`` obstacles or other flying UAVs the radar's obstacle slots show, nearest first.

    Those whose 50 m zone is within ``radar_range_m`` (module docstring). With neighbour grids
    among near-grid candidates: ``near``, or built here when ``None``. MVP at the pilot's
    information (``control.mvp_radar``) resolves against exactly these.
    """
    ph, se = params.physics, params.sensing
    n_uav = state.pos.shape[0]
    pos, present = obstacle_positions(state)
    vel = obstacle_velocities(state)
    grow_m, _ = zone_growth(state, params, limits)
    is_uav = jnp.arange(pos.shape[0]) >= pos.shape[0] - n_uav
    grid = limits.neighbours
    if grid is None:
        not_self = ~jnp.eye(n_uav, pos.shape[0], k=pos.shape[0] - n_uav, dtype=bool)
        rx, ry = pos[None, :, 0] - state.pos[:, 0:1], pos[None, :, 1] - state.pos[:, 1:2]
        wx, wy = vel[None, :, 0] - state.vel[:, 0:1], vel[None, :, 1] - state.vel[:, 1:2]
        seen, is_uav = present[None, :] & not_self, is_uav[None, :]
        entity, ties = jnp.arange(pos.shape[0], dtype=jnp.int32)[None, :], None
        grow = None if grow_m is None else grow_m[None, :]
    else:
        cand = near if near is not None else nb.candidates(
            state.pos, pos, present, grid.near_m, limits.extent_m, grid.near_slots, state.flying)
        at, w = nb.take(pos, cand), nb.take(vel, cand)
        rx, ry = at[..., 0] - state.pos[:, 0:1], at[..., 1] - state.pos[:, 1:2]
        wx, wy = w[..., 0] - state.vel[:, 0:1], w[..., 1] - state.vel[:, 1:2]
        own = cand.idx == (pos.shape[0] - n_uav + jnp.arange(n_uav))[:, None]
        seen, is_uav = cand.real & ~own, nb.take(is_uav, cand)
        entity = ties = cand.idx
        grow = None if grow_m is None else nb.take(grow_m, cand)
    if grow is not None:
        rx, ry = as_model_zone(rx, ry, grow)
    in_range = rx * rx + ry * ry <= (se.radar_range_m + ph.obstacle_safety_m) ** 2
    return _pick(rx, ry, wx, wy, is_uav, seen & in_range, entity, k, ties)


def pick_ppzs(state: AirspaceState, params, limits, k: int) -> Picked:
    """The ``k`` active PPZs the radar's PPZ slots show (boundary within ``ppz_range_m``)."""
    ph, se = params.physics, params.sensing
    _, grow_m = zone_growth(state, params, limits)
    rx = state.ppz_pos[None, :, 0] - state.pos[:, 0:1]
    ry = state.ppz_pos[None, :, 1] - state.pos[:, 1:2]
    if grow_m is not None:
        rx, ry = as_model_zone(rx, ry, grow_m[None, :])
    reach = se.ppz_range_m + ph.ppz_safety_m
    seen = state.ppz_active[None, :] & (rx * rx + ry * ry <= reach**2)
    zero = jnp.zeros_like(rx)
    entity = jnp.arange(rx.shape[1], dtype=jnp.int32)[None, :]
    return _pick(rx, ry, zero, zero, jnp.zeros(rx.shape[1:], bool), seen, entity, k)


def _obstacle_slots(state: AirspaceState, params, k: int, c, s, limits,
                    near: nb.Candidates | None) -> jax.Array:
    """(U, k * 7) values of the obstacle slots (``pick_obstacles``)."""
    ph, se = params.physics, params.sensing
    slots = _slots(pick_obstacles(state, params, limits, k, near), c, s,
                   se.radar_range_m + ph.obstacle_safety_m, 2.0 * ph.max_speed_mps,
                   ph.obstacle_safety_m, se.radar_range_m)
    return slots.reshape(state.pos.shape[0], -1)


def _ppz_slots(state: AirspaceState, params, k: int, c, s, limits) -> jax.Array:
    """(U, k * 4) values of the PPZ slots (``pick_ppzs``)."""
    ph, se = params.physics, params.sensing
    slots = _slots(pick_ppzs(state, params, limits, k), c, s, se.ppz_range_m + ph.ppz_safety_m,
                   1.0, ph.ppz_safety_m, se.ppz_range_m)
    # Keep rel position, closeness and present (PPZs do not move and are not UAVs).
    return slots[..., jnp.array([0, 1, 4, 6])].reshape(state.pos.shape[0], -1)


def encode_radar(state: AirspaceState, params, limits, k_obstacles: int,
                 k_ppz: int, near: nb.Candidates | None = None) -> jax.Array:
    """(U, 5 + 7 k_obstacles + 4 k_ppz) radar observation of every UAV (module docstring).

    ``limits``: the ``EnvLimits`` (the airspace's extent; a map's zones are sensed as zones of
    the model's radius with the same nearest edge, ``sensing.zone_growth``; with
    ``limits.neighbours`` obstacles and UAVs are sought among near-grid candidates: ``near``,
    those ``sensing.sense`` built, or built here).
    """
    c, s = destination_frame(state)
    return jnp.concatenate([
        _own(state, params, limits.extent_m, c, s),
        _obstacle_slots(state, params, k_obstacles, c, s, limits, near),
        _ppz_slots(state, params, k_ppz, c, s, limits),
    ], axis=-1)


def radar_layout(name: str, k_obstacles: int, k_ppz: int) -> ObsLayout:
    """The radar layout with ``k_obstacles`` obstacle and ``k_ppz`` PPZ slots (this module)."""

    def encode(state: AirspaceState, sensed, params, limits) -> jax.Array:
        near = None if sensed is None else sensed.near
        return encode_radar(state, params, limits, k_obstacles, k_ppz, near)

    w_o, w_p = OBSTACLE_SLOT_WIDTH, PPZ_SLOT_WIDTH
    return ObsLayout(
        name=name,
        fields=(
            ObsField("dest_dist", 1, "dest", "distance to the destination / position_scale_m"),
            ObsField("vel", 2, 1.0, "own velocity / max_speed_mps, destination frame"),
            ObsField("edge", 2, 1.0, "unit vector to the nearest border * its closeness"),
            ObsField("obstacles", k_obstacles * w_o, 1.0,
                     f"{k_obstacles} nearest obstacles or UAVs x (rel pos, rel vel, closeness, "
                     "is_uav, present)"),
            ObsField("ppzs", k_ppz * w_p, 1.0,
                     f"{k_ppz} nearest PPZs x (rel centre pos, closeness, present)"),
        ),
        encode=encode,
        sets=(SlotSet("obstacles", k_obstacles, OBSTACLE_VALUES),
              SlotSet("ppzs", k_ppz, PPZ_VALUES)),
        to_world=action_to_world,
        from_world=action_from_world,
        action_frame="destination frame (x toward the destination, y to its left)",
    )


RADAR_SLOTS = {"k_obstacles": 8, "k_ppz": 3}
"""The slots of the registered radar layout (and of the route layout built on it)."""

RADAR_LAYOUT = register_layout(radar_layout("radar", **RADAR_SLOTS))
"""The radar layout: 8 obstacle slots and 3 PPZ slots (73 values)."""
