"""Reset on a map: its fixed zones and obstacles, and UAVs flying between its vertiports.

An airspace of ``limits.scene`` (a ``FixedScene``) holds the map's static obstacles, dynamic
obstacles and PPZs in the first slots of each kind, with their own radii and speeds; the slots
after them take the random entities ``params.scenario`` asks for, drawn as on any airspace
(``scenario.place_entities``, clear of the vertiports the UAVs use). Each UAV's origin is a
vertiport drawn by the map's demand weights, its destination another one drawn by the same
weights among the rest. Every UAV starts ``WAITING`` at its origin and leaves as
``departures.release`` allows (the first of each vertiport at once). A scene whose pads sequence
(``FixedScene.sequenced``) gets its ``pads.Pads``. A dynamic obstacle starts
at a uniform point of its path, going either way.

An episode on a map lasts ``map_max_steps``: ``MAP_TIME_FACTOR`` times the longest trip between
two of its vertiports at full speed (room for queues and detours), or the model's 800 steps if
more.

``draw_airspace`` is the reset of any limits: on its map, or drawn at random
(``scenario.reset_state``).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxuam.airspace.departures import release
from jaxuam.airspace.pads import empty_pads
from jaxuam.airspace.scenario import place_entities, reset_state
from jaxuam.airspace.state import ABSENT, WAITING, AirspaceState
from jaxuam.config import EnvLimits, EnvParams, FixedScene, Physics

MAP_TIME_FACTOR = 2.0
"""A map's episode lasts this many times its longest trip at full speed (module docstring)."""


def map_max_steps(scene: FixedScene, physics: Physics) -> int:
    """Steps of an episode on ``scene``: ``MAP_TIME_FACTOR`` x its longest trip, at least 800."""
    longest_s = scene.longest_trip_m / float(physics.max_speed_mps)
    return max(int(physics.max_steps), math.ceil(MAP_TIME_FACTOR * longest_s / float(physics.dt_s)))


def vertiport_endpoints(key: jax.Array, scene: FixedScene, n_slots: int) -> tuple[jax.Array, jax.Array]:
    """(origins, destinations) (U, 2) m: two different vertiports per UAV, drawn by weight."""
    ports = jnp.asarray(np.asarray(scene.vertiports, np.float32))
    logw = jnp.log(jnp.asarray(np.asarray(scene.weights, np.float32)))
    k_o, k_d = jax.random.split(key)
    o = jax.random.categorical(k_o, logw, shape=(n_slots,))
    others = jnp.where(jnp.arange(ports.shape[0])[None, :] == o[:, None], -jnp.inf, logw[None, :])
    d = jax.random.categorical(k_d, others, axis=-1)
    return ports[o], ports[d]


def _fixed_dynamic(key: jax.Array, scene: FixedScene) -> dict[str, jax.Array]:
    """The map's dynamic obstacles: path centre, axis, half-length, speed, offset, direction."""
    a = np.asarray(scene.dyn_a, np.float32).reshape(-1, 2)
    b = np.asarray(scene.dyn_b, np.float32).reshape(-1, 2)
    half = np.linalg.norm(b - a, axis=-1) / 2.0
    axis = (b - a) / np.maximum(2.0 * half, 1e-6)[:, None]
    k_off, k_dir = jax.random.split(key)
    n = a.shape[0]
    return {
        "center": jnp.asarray((a + b) / 2.0), "axis": jnp.asarray(axis),
        "half": jnp.asarray(half), "speed": jnp.asarray(np.asarray(scene.dyn_speed_mps, np.float32)),
        "offset": jax.random.uniform(k_off, (n,), minval=-1.0, maxval=1.0) * half,
        "dir": jnp.where(jax.random.bernoulli(k_dir, 0.5, (n,)), 1.0, -1.0),
    }


def _points(items) -> jax.Array:
    return jnp.asarray(np.asarray(items, np.float32).reshape(-1, 2))


def _radii(items) -> jax.Array:
    return jnp.asarray(np.asarray(items, np.float32).reshape(-1))


def reset_on_map(key: jax.Array, limits: EnvLimits, params: EnvParams) -> AirspaceState:
    """Draw an airspace on ``limits.scene`` (module docstring). Pure and jittable."""
    scene, sc, ph = limits.scene, params.scenario, params.physics
    keys = jax.random.split(key, 8)
    u = limits.max_uavs
    uav_active = jnp.arange(u) < sc.n_uavs
    origins, dests = vertiport_endpoints(keys[0], scene, u)
    n_s, n_d, n_p = len(scene.static), len(scene.dyn_a), len(scene.ppz)
    extra = place_entities(keys[2:], limits, params, origins, dests, uav_active,
                           (limits.max_static - n_s, limits.max_dynamic - n_d,
                            limits.max_ppz - n_p))
    fixed = _fixed_dynamic(keys[1], scene)
    f32 = jnp.float32

    def cat(a, b, dtype=f32):
        return jnp.concatenate([jnp.asarray(a).astype(dtype), jnp.asarray(b).astype(dtype)])

    def on(n):
        return jnp.ones((n,), bool)

    state = AirspaceState(
        time=jnp.zeros((), jnp.int32),
        pos=origins.astype(f32), vel=jnp.zeros((u, 2), f32),
        origin=origins.astype(f32), dest=dests.astype(f32),
        status=jnp.where(uav_active, WAITING, ABSENT).astype(jnp.int32),
        static_pos=cat(_points(scene.static), extra.static_pos),
        static_active=cat(on(n_s), extra.static_active, bool),
        static_radius_m=cat(_radii(scene.static_radius_m),
                            jnp.full((limits.max_static - n_s,), ph.obstacle_safety_m)),
        dyn_center=cat(fixed["center"], extra.dyn_center),
        dyn_axis=cat(fixed["axis"], extra.dyn_axis),
        dyn_half_path=cat(fixed["half"], jnp.full((limits.max_dynamic - n_d,), ph.dyn_half_path_m)),
        dyn_speed=cat(fixed["speed"], extra.dyn_speed),
        dyn_offset=cat(fixed["offset"], extra.dyn_offset),
        dyn_dir=cat(fixed["dir"], extra.dyn_dir),
        dyn_active=cat(on(n_d), extra.dyn_active, bool),
        ppz_pos=cat(_points(scene.ppz), extra.ppz_pos),
        ppz_active=cat(on(n_p), extra.ppz_active, bool),
        ppz_radius_m=cat(_radii(scene.ppz_radius_m),
                         jnp.full((limits.max_ppz - n_p,), ph.ppz_safety_m)),
        pads=empty_pads(len(scene.vertiports), u) if scene.sequenced else None,
    )
    return release(state, scene, ph.dt_s)


def draw_airspace(key: jax.Array, limits: EnvLimits, params: EnvParams) -> AirspaceState:
    """A fresh airspace for ``limits``: on its map, or drawn at random. Pure and jittable."""
    if limits.scene is not None:
        return reset_on_map(key, limits, params)
    return reset_state(key, limits, params)
