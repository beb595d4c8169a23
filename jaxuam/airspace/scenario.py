"""Reset: draw origins, destinations, obstacles, PPZs and dynamic-obstacle paths for one airspace.

Every draw is loop-free with a fixed number of candidates, so ``reset`` is one static program:

* Origins sit on a jittered grid (cell side ``origin_spacing_m * origin_cell_factor``, jitter
  ``(cell - spacing) / 2`` per axis), so any two are at least ``origin_spacing_m`` apart. Cells are
  shuffled; UAV ``i`` takes cell ``i`` of the shuffle. A lone UAV is uniform over the usable square.
* A destination is the first of ``destination_candidates`` uniform draws (then
  ``spacing_candidates`` more) at least ``min_trip_m`` from its origin and ``endpoint_spacing_m``
  from every other origin and every destination drawn before it (UAVs are served in index order,
  one ``lax.scan``); without one, the first draw far enough from the origin, or else the corner of
  the usable square farthest from the origin.
* Obstacle / PPZ ``k`` belongs to UAV ``k mod n_uavs``. It is placed at a random fraction ``t`` of
  that UAV's trip plus a random lateral offset (it stands in the way). It takes the first of
  ``placement_candidates`` placements whose safety zone (for a dynamic obstacle: along its whole
  path) stays ``endpoint_clearance_m`` clear of every origin and destination, or else the first
  clear one of ``uniform_candidates`` uniform draws over the usable square (the fallback that keeps
  the requested counts); if none is clear, the entity is left out (inactive). ``validate`` refuses
  configurations where that is expected for more than ``MAX_UNPLACED_SHARE`` of the entities.
  Origins and destinations are therefore never inside a zone. With ``uniform_placement`` only the
  uniform draws are used (the same clearance rule applies).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxuam.airspace.geometry import norm, perpendicular, point_segment_distance, unit
from jaxuam.airspace.state import ABSENT, FLYING, AirspaceState
from jaxuam.config import EnvLimits, EnvParams


def origin_grid(limits: EnvLimits) -> tuple[np.ndarray, float]:
    """Cell centres (K, 2) of the origin grid in metres, and the cell side in metres (static)."""
    k = max(limits.origin_grid_per_axis, 1)
    cell = limits.usable_m / k
    centres_1d = limits.edge_margin_m + cell * (np.arange(k) + 0.5)
    gx, gy = np.meshgrid(centres_1d, centres_1d, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel()], axis=-1).astype(np.float32), float(cell)


def sample_origins(key: jax.Array, limits: EnvLimits, params: EnvParams) -> jax.Array:
    """(U, 2) origins, pairwise at least ``origin_spacing_m`` apart (metres)."""
    centres, cell = origin_grid(limits)
    k_perm, k_jit = jax.random.split(key)
    order = jax.random.permutation(k_perm, centres.shape[0])
    idx = order[jnp.arange(limits.max_uavs) % centres.shape[0]]
    half = jnp.where(
        params.scenario.n_uavs == 1, cell / 2.0, (cell - limits.origin_spacing_m) / 2.0
    )
    jitter = jax.random.uniform(k_jit, (limits.max_uavs, 2), minval=-1.0, maxval=1.0) * half
    return jnp.asarray(centres)[idx] + jitter


def sample_destinations(key: jax.Array, origins: jax.Array, limits: EnvLimits,
                        params: EnvParams) -> jax.Array:
    """(U, 2) destinations inside the usable square, spaced from every other endpoint (metres).

    The first ``destination_candidates`` draws come from ``key`` and the ``spacing_candidates``
    more from a key of their own, so a lone UAV's destination does not depend on the latter.
    """
    sc = params.scenario
    lo, hi = limits.edge_margin_m, limits.area_m - limits.edge_margin_m
    u = limits.max_uavs
    first = jax.random.uniform(key, (u, limits.destination_candidates, 2), minval=lo, maxval=hi)
    more = jax.random.uniform(jax.random.fold_in(key, 1), (u, limits.spacing_candidates, 2),
                              minval=lo, maxval=hi)
    cand = jnp.concatenate([first, more], axis=1)  # (U, C, 2)
    far_enough = norm(cand - origins[:, None, :]) >= sc.min_trip_m  # (U, C)
    active = jnp.arange(u) < sc.n_uavs
    centre = (lo + hi) / 2.0
    corner = jnp.where(origins < centre, hi, lo)  # the farthest corner, per axis

    def pick(dests, i):
        # dests: (U, 2) destinations so far; slots >= i are not drawn yet (masked below).
        others = active & (jnp.arange(u) != i)
        before = others & (jnp.arange(u) < i)
        gap_o = norm(cand[i][:, None, :] - origins[None, :, :])  # (C, U)
        gap_d = norm(cand[i][:, None, :] - dests[None, :, :])
        spaced = jnp.all(((gap_o >= sc.endpoint_spacing_m) | ~others[None, :])
                         & ((gap_d >= sc.endpoint_spacing_m) | ~before[None, :]), axis=-1)
        good = far_enough[i] & spaced
        k = jnp.where(jnp.any(good), jnp.argmax(good), jnp.argmax(far_enough[i]))
        dest = jnp.where(jnp.any(far_enough[i]), cand[i, k], corner[i])
        return dests.at[i].set(dest), None

    dests, _ = jax.lax.scan(pick, jnp.zeros((u, 2), cand.dtype), jnp.arange(u))
    return dests


def _place_along_trips(
    key: jax.Array,
    n_slots: int,
    count: jax.Array,
    origins: jax.Array,
    dests: jax.Array,
    uav_active: jax.Array,
    n_uavs: jax.Array,
    t_lo: jax.Array,
    t_hi: jax.Array,
    lateral_m: jax.Array,
    clearance_m: jax.Array,
    half_path_m: jax.Array | float,
    n_candidates: int,
    n_uniform: int,
    uniform: jax.Array,
    square_m: tuple[float, np.ndarray],
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Place ``n_slots`` entities along their owners' trips (else uniformly), or uniformly.

    ``n_candidates`` draws along the trip come first, then ``n_uniform`` uniform ones: the first
    clear eligible draw is taken (with ``uniform`` only the uniform ones are eligible). Returns
    (centre (n, 2) m, path axis (n, 2) unit, active (n,) bool). With ``half_path_m > 0`` the entity
    sweeps ``centre +- half_path_m * axis`` and the whole path must be clear. Uniform candidates
    are drawn in ``square_m`` = (lo, hi (2,)), per axis, from a key of their own, so the along-trip
    draws are the same with or without them.
    """
    owner = jnp.arange(n_slots) % jnp.maximum(n_uavs, 1)
    o, d = origins[owner], dests[owner]  # (n, 2)
    trip = d - o
    axis = unit(perpendicular(trip))
    k_t, k_l = jax.random.split(key)
    t = jax.random.uniform(k_t, (n_slots, n_candidates), minval=t_lo, maxval=t_hi)
    lat = jax.random.uniform(k_l, (n_slots, n_candidates), minval=-1.0, maxval=1.0) * lateral_m
    along = o[:, None, :] + t[..., None] * trip[:, None, :] + lat[..., None] * axis[:, None, :]
    spread = jax.random.uniform(jax.random.fold_in(key, 1), (n_slots, n_uniform, 2),
                                minval=square_m[0], maxval=square_m[1])
    cand = jnp.concatenate([along, spread], axis=1)  # (n, C + C_u, 2): along the trip first
    eligible = jnp.where(uniform != 0, jnp.arange(cand.shape[1]) >= n_candidates, True)
    ends_a = cand - half_path_m * axis[:, None, :]  # (n, C + C_u, 2)
    ends_b = cand + half_path_m * axis[:, None, :]
    endpoints = jnp.concatenate([origins, dests], axis=0)  # (2U, 2)
    endpoint_on = jnp.concatenate([uav_active, uav_active], axis=0)
    gap = point_segment_distance(
        endpoints[None, None, :, :], ends_a[:, :, None, :], ends_b[:, :, None, :]
    )  # (n, C, 2U)
    clear = jnp.all((gap > clearance_m) | ~endpoint_on, axis=-1) & eligible  # (n, C)
    first = jnp.argmax(clear, axis=1)
    centre = jnp.take_along_axis(cand, first[:, None, None], axis=1)[:, 0]
    active = (jnp.arange(n_slots) < count) & jnp.any(clear, axis=1)
    return centre, axis, active


def usable_box(limits: EnvLimits) -> tuple[float, np.ndarray]:
    """(low, high (2,)) corners of the box where endpoints and entities are drawn, metres."""
    return limits.edge_margin_m, np.asarray(limits.extent_m, np.float32) - limits.edge_margin_m


@struct.dataclass
class Placed:
    """Drawn static obstacles, dynamic obstacles and PPZs (``place_entities``), metres and m/s."""

    static_pos: jax.Array
    static_active: jax.Array
    dyn_center: jax.Array
    dyn_axis: jax.Array
    dyn_active: jax.Array
    dyn_speed: jax.Array
    dyn_offset: jax.Array
    dyn_dir: jax.Array
    ppz_pos: jax.Array
    ppz_active: jax.Array


def place_entities(keys: jax.Array, limits: EnvLimits, params: EnvParams, origins: jax.Array,
                   dests: jax.Array, uav_active: jax.Array,
                   slots: tuple[int, int, int]) -> Placed:
    """Draw ``params.scenario``'s obstacles and PPZs into (static, dynamic, PPZ) ``slots``.

    Along the UAVs' trips or uniformly (module docstring), clear of every endpoint; ``keys`` is
    (6, 2), one key per draw.
    """
    sc, ph = params.scenario, params.physics
    box = usable_box(limits)

    def place(k, n_slots, count, t_lo, t_hi, lateral, safety, half_path=0.0):
        return _place_along_trips(
            k, n_slots, count, origins, dests, uav_active, sc.n_uavs, t_lo, t_hi, lateral,
            safety + sc.endpoint_clearance_m, half_path, limits.placement_candidates,
            limits.uniform_candidates, sc.uniform_placement, box,
        )

    n_static, n_dyn, n_ppz = slots
    static_pos, _, static_active = place(
        keys[0], n_static, sc.n_static, sc.static_t_lo, sc.static_t_hi,
        sc.static_lateral_m, ph.obstacle_safety_m,
    )
    # Dynamic obstacles sit on the line (no lateral offset) and sweep across it.
    dyn_center, dyn_axis, dyn_active = place(
        keys[1], n_dyn, sc.n_dynamic, sc.dyn_t_lo, sc.dyn_t_hi, 0.0,
        ph.obstacle_safety_m, ph.dyn_half_path_m,
    )
    ppz_pos, _, ppz_active = place(
        keys[2], n_ppz, sc.n_ppz, sc.ppz_t_lo, sc.ppz_t_hi, sc.ppz_lateral_m, ph.ppz_safety_m,
    )
    dyn_speed = jax.random.uniform(
        keys[3], (n_dyn,), minval=ph.dyn_speed_min_mps, maxval=ph.dyn_speed_max_mps
    )
    dyn_offset = jax.random.uniform(
        keys[4], (n_dyn,), minval=-ph.dyn_half_path_m, maxval=ph.dyn_half_path_m
    )
    dyn_dir = jnp.where(jax.random.bernoulli(keys[5], 0.5, (n_dyn,)), 1.0, -1.0)
    return Placed(static_pos, static_active, dyn_center, dyn_axis, dyn_active, dyn_speed,
                  dyn_offset, dyn_dir, ppz_pos, ppz_active)


def reset_state(key: jax.Array, limits: EnvLimits, params: EnvParams) -> AirspaceState:
    """Draw a fresh airspace. Pure and jittable; ``params`` may be traced (counts included)."""
    sc, ph = params.scenario, params.physics
    keys = jax.random.split(key, 8)
    uav_active = jnp.arange(limits.max_uavs) < sc.n_uavs
    origins = sample_origins(keys[0], limits, params)
    dests = sample_destinations(keys[1], origins, limits, params)
    p = place_entities(keys[2:], limits, params, origins, dests, uav_active,
                       (limits.max_static, limits.max_dynamic, limits.max_ppz))
    f32 = jnp.float32
    return AirspaceState(
        time=jnp.zeros((), jnp.int32),
        pos=origins.astype(f32),
        vel=jnp.zeros((limits.max_uavs, 2), f32),
        origin=origins.astype(f32),
        dest=dests.astype(f32),
        status=jnp.where(uav_active, FLYING, ABSENT).astype(jnp.int32),
        static_pos=p.static_pos.astype(f32),
        static_active=p.static_active,
        static_radius_m=jnp.full((limits.max_static,), ph.obstacle_safety_m, f32),
        dyn_center=p.dyn_center.astype(f32),
        dyn_axis=p.dyn_axis.astype(f32),
        dyn_half_path=jnp.full((limits.max_dynamic,), ph.dyn_half_path_m, f32),
        dyn_speed=p.dyn_speed.astype(f32),
        dyn_offset=p.dyn_offset.astype(f32),
        dyn_dir=p.dyn_dir.astype(f32),
        dyn_active=p.dyn_active,
        ppz_pos=p.ppz_pos.astype(f32),
        ppz_active=p.ppz_active,
        ppz_radius_m=jnp.full((limits.max_ppz,), ph.ppz_safety_m, f32),
    )
