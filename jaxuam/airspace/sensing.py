"""What each UAV senses: the nearest obstacle and PPZ; the paper's observation layout built from it.

``sense`` finds every UAV's nearest obstacle and PPZ and encodes the observation in the layout the
static ``EnvLimits.obs_layout`` names (``jaxuam.layouts``: the layout type and its registry). A
layout is registered in the file of its encoder: the paper's here, the radar's in
``jaxuam.airspace.radar``; the plain reference model registers its own encoder for the same name.

The paper's layout ``"paper"`` (the same for every stage, so any policy transfers to any stage;
paper Eq. 3 and the obstacle environment of Training):

    [0:2] d_f / position_scale_m       vector to the destination
    [2:4] e_O * closeness_O            nearest obstacle (static, dynamic or another flying UAV)
    [4:6] e_PPZ * closeness_PPZ        nearest PPZ
    [6:8] v / max_speed_mps            velocity

``e`` is the unit vector from the UAV toward the entity. ``closeness = clip(1 - gap / range, 0, 1)``
where ``gap`` is the distance to the entity's safety boundary (50 m for obstacles, 1000 m for PPZs)
and ``range`` is ``obstacle_range_m`` or ``ppz_range_m``: 1 on the boundary, falling to 0 at the edge
of sensing. **Sentinel:** an absent entity, or one beyond sensing range, reads (0, 0) -- the value an
entity takes as it recedes out of range, so the observation is continuous when one comes into view.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxuam.airspace import neighbours as nb
from jaxuam.airspace.geometry import as_model_zone, unit
from jaxuam.airspace.state import AirspaceState
from jaxuam.layouts import OBS_LAYOUTS, ObsField, ObsLayout, register_layout

SENTINEL = (0.0, 0.0)
"""Value of the obstacle / PPZ slots of the paper layout when nothing is present or in range."""


@struct.dataclass
class Sensed:
    """Sensing of every UAV of one airspace.

    Attributes:
        obs: (U, size) observation vectors of the layout (the paper's in the module docstring).
        toward_obstacle: (U, 2) unit vector to the nearest obstacle (zero if none).
        obstacle_closeness: (U,) in [0, 1]; 0 when none is in range.
        toward_ppz: (U, 2) unit vector to the nearest PPZ centre (zero if none).
        ppz_closeness: (U,) in [0, 1]; 0 when none is in range.
        nearest_obstacle_m: (U,) distance to the nearest obstacle, metres (inf if none).
        overflow: () bool, a neighbour grid's strip held more entities than its slots.
        near: with neighbour grids, every UAV's near-grid candidates among
            ``obstacle_positions`` (the radar reuses them); else ``None``.
    """

    obs: jax.Array
    toward_obstacle: jax.Array
    obstacle_closeness: jax.Array
    toward_ppz: jax.Array
    ppz_closeness: jax.Array
    nearest_obstacle_m: jax.Array
    overflow: jax.Array
    near: nb.Candidates | None = None


def _nearest(ent_pos: jax.Array, uav_pos: jax.Array, mask: jax.Array,
             grow_m: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
    """Nearest masked entity per UAV: ``ent_pos`` (K, 2), ``uav_pos`` (U, 2), ``mask`` (U, K).

    ``grow_m`` (K,): each entity's radius less the model's, metres; it is then sensed as a zone
    of the model's radius with the same nearest edge (``geometry.as_model_zone``; a map's).

    Returns (vector from the UAV to it (U, 2), distance (U,), inf where the mask is empty). Ties
    go to the lower entity index.
    """
    if ent_pos.shape[0] == 0:
        return jnp.zeros_like(uav_pos), jnp.full(uav_pos.shape[:1], jnp.inf, uav_pos.dtype)
    # (K, U) layout: reducing over the major axis vectorises over the UAVs on XLA's CPU backend.
    rx = ent_pos[:, None, 0] - uav_pos[None, :, 0]
    ry = ent_pos[:, None, 1] - uav_pos[None, :, 1]
    if grow_m is not None:
        rx, ry = as_model_zone(rx, ry, grow_m[:, None])
    entity = jnp.broadcast_to(jnp.arange(ent_pos.shape[0], dtype=jnp.int32)[:, None], rx.shape)
    return _reduce_nearest(rx, ry, mask.T, entity)


def _nearest_candidates(ent_pos: jax.Array, uav_pos: jax.Array, grow_m: jax.Array | None,
                        cand: nb.Candidates) -> tuple[jax.Array, jax.Array]:
    """``_nearest`` among near-grid candidates ``cand`` (the UAVs last among the entities).

    The same vector and distance wherever the nearest entity is within the grid's cell (the
    closeness is 0 beyond ``obstacle_range_m`` < the cell in any case), ties to the lower entity
    index as there; inf beyond it.
    """
    n_uav = uav_pos.shape[0]
    own = cand.idx == (ent_pos.shape[0] - n_uav + jnp.arange(n_uav))[:, None]
    got = nb.take(ent_pos, cand)
    rx, ry = got[..., 0] - uav_pos[:, None, 0], got[..., 1] - uav_pos[:, None, 1]
    if grow_m is not None:
        rx, ry = as_model_zone(rx, ry, nb.take(grow_m, cand))
    return _reduce_nearest(rx.T, ry.T, (cand.real & ~own).T, cand.idx.T)


def _reduce_nearest(rx: jax.Array, ry: jax.Array, mask: jax.Array,
                    entity: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Nearest of (K, U) relative positions under ``mask`` (K, U): (vector (U, 2), distance (U,)).

    One variadic min-reduction carries the vector along with the distance (argmin and a gather,
    or a (U, K, 2) intermediate, are several times slower on XLA's CPU backend). ``entity``
    (K, U) int32 breaks ties: the lower index wins, whatever order the entities come in (dense
    pairs and neighbour-grid candidates agree).
    """
    d2 = jnp.where(mask, rx * rx + ry * ry, jnp.inf)
    # Masked entities read (inf, 0, 0, last), the reduction's identity: none can win a tie.
    last = jnp.array(jnp.iinfo(jnp.int32).max, jnp.int32)
    rx, ry, entity = jnp.where(mask, rx, 0.0), jnp.where(mask, ry, 0.0), jnp.where(mask, entity, last)

    def keep_nearer(a, b):
        take_b = (b[0] < a[0]) | ((b[0] == a[0]) & (b[3] < a[3]))
        return tuple(jnp.where(take_b, bi, ai) for ai, bi in zip(a, b, strict=True))

    zero = jnp.zeros((), rx.dtype)
    d2_min, vx, vy, _ = jax.lax.reduce((d2, rx, ry, entity), (zero + jnp.inf, zero, zero, last),
                                       keep_nearer, (0,))
    return jnp.stack([vx, vy], axis=-1), jnp.sqrt(d2_min)


def _closeness(dist: jax.Array, safety_m: jax.Array, range_m: jax.Array) -> jax.Array:
    return jnp.where(jnp.isfinite(dist), jnp.clip(1.0 - (dist - safety_m) / range_m, 0.0, 1.0), 0.0)


def obstacle_positions(state: AirspaceState) -> tuple[jax.Array, jax.Array]:
    """Everything a UAV must keep 50 m from: static, dynamic obstacles and the UAVs themselves.

    Returns (positions (S + D + U, 2) m, entity mask (S + D + U,)); the UAVs come last.
    """
    pos = jnp.concatenate([state.static_pos, state.dyn_pos, state.pos], axis=0)
    mask = jnp.concatenate([state.static_active, state.dyn_active, state.flying], axis=0)
    return pos, mask


def obstacle_velocities(state: AirspaceState) -> jax.Array:
    """(S + D + U, 2) velocities (m/s) of ``obstacle_positions``' entities, in its order."""
    return jnp.concatenate([jnp.zeros_like(state.static_pos), state.dyn_vel, state.vel], axis=0)


def obstacle_radii(state: AirspaceState, params) -> jax.Array:
    """(S + D + U,) safety radii (m) of ``obstacle_positions``' entities, in its order."""
    n_moving = state.dyn_pos.shape[0] + state.pos.shape[0]
    return jnp.concatenate([state.static_radius_m,
                            jnp.full((n_moving,), params.physics.obstacle_safety_m)])


def zone_growth(state: AirspaceState, params,
                limits) -> tuple[jax.Array | None, jax.Array | None]:
    """How much larger than the model's each zone is, metres: (obstacles (S + D + U,), PPZs (P,)).

    ``None`` for an airspace drawn at random (every zone of the model's radius); on a map
    (``limits.scene``) the static obstacles' and PPZs' radii less the model's, 0 for the rest.
    """
    if limits.scene is None:
        return None, None
    ph = params.physics
    rest = jnp.zeros((state.dyn_pos.shape[0] + state.pos.shape[0],), jnp.float32)
    return (jnp.concatenate([state.static_radius_m - ph.obstacle_safety_m, rest]),
            state.ppz_radius_m - ph.ppz_safety_m)


def sense(state: AirspaceState, params, limits) -> Sensed:
    """Sense every UAV's surroundings and encode its observation in ``limits.obs_layout``.

    ``limits`` is the ``EnvLimits`` (its layout, airspace size and neighbour grids: with
    ``limits.neighbours`` the nearest obstacle is sought among near-grid candidates, and
    ``nearest_obstacle_m`` is inf beyond the grid's cell). Absent UAVs read all zeros.
    """
    ph, se = params.physics, params.sensing
    n_uav = state.pos.shape[0]
    ent_pos, ent_mask = obstacle_positions(state)
    n_other = ent_pos.shape[0] - n_uav
    grow_obs, grow_ppz = zone_growth(state, params, limits)
    grid = limits.neighbours
    if grid is None:
        is_self = jnp.concatenate(
            [jnp.zeros((n_uav, n_other), bool), jnp.eye(n_uav, dtype=bool)], axis=1
        )
        obs_vec, obs_dist = _nearest(ent_pos, state.pos, ent_mask[None, :] & ~is_self, grow_obs)
        near, overflow = None, jnp.zeros((), bool)
    else:
        near = nb.candidates(state.pos, ent_pos, ent_mask, grid.near_m, limits.extent_m,
                             grid.near_slots, state.flying)
        obs_vec, obs_dist = _nearest_candidates(ent_pos, state.pos, grow_obs, near)
        overflow = near.overflow
    ppz_mask = jnp.broadcast_to(state.ppz_active, (n_uav, state.ppz_pos.shape[0]))
    ppz_vec, ppz_dist = _nearest(state.ppz_pos, state.pos, ppz_mask, grow_ppz)
    c_obs = _closeness(obs_dist, ph.obstacle_safety_m, se.obstacle_range_m)
    c_ppz = _closeness(ppz_dist, ph.ppz_safety_m, se.ppz_range_m)
    e_obs, e_ppz = unit(obs_vec), unit(ppz_vec)
    sensed = Sensed(jnp.zeros((n_uav, 0)), e_obs, c_obs, e_ppz, c_ppz, obs_dist, overflow, near)
    obs = OBS_LAYOUTS[limits.obs_layout].encode(state, sensed, params, limits)
    obs = jnp.where(state.active[:, None], obs, 0.0).astype(jnp.float32)
    return sensed.replace(obs=obs)


def observe(state: AirspaceState, params, limits) -> jax.Array:
    """(U, size) observation of every UAV in ``limits.obs_layout`` (module docstring)."""
    return sense(state, params, limits).obs


def _encode_paper(state: AirspaceState, sensed: Sensed, params, limits) -> jax.Array:
    """The paper's 8 values: ``[d_f / scale, e_O c_O, e_PPZ c_PPZ, v / v_max]``."""
    del limits
    ph, se = params.physics, params.sensing
    return jnp.concatenate(
        [
            (state.dest - state.pos) / se.position_scale_m,
            sensed.toward_obstacle * sensed.obstacle_closeness[:, None],
            sensed.toward_ppz * sensed.ppz_closeness[:, None],
            state.vel / ph.max_speed_mps,
        ],
        axis=-1,
    )


PAPER_LAYOUT = register_layout(ObsLayout(
    name="paper",
    fields=(
        ObsField("dest", 2, "dest", "d_f / position_scale_m, vector to the destination"),
        ObsField("obstacle", 2, 1.0, "e_O * closeness of the nearest obstacle or UAV"),
        ObsField("ppz", 2, 1.0, "e_PPZ * closeness of the nearest PPZ"),
        ObsField("vel", 2, 1.0, "v / max_speed_mps"),
    ),
    encode=_encode_paper,
))
"""The paper's layout (module docstring)."""


def world_action(obs_layout: str, state: AirspaceState, action: jax.Array) -> jax.Array:
    """A policy's (U, 2) action in layout ``obs_layout``'s frame, turned into the world frame."""
    return OBS_LAYOUTS[obs_layout].to_world(state, action)


OBS_SLICES = PAPER_LAYOUT.slices
"""Where each quantity sits in the paper layout's observation vector."""
