"""One recorded episode: every UAV's position, velocity, acceleration and status at every step.

Used for the paper's time-series figures (8, 9, 12, 13): the rollout engine with ``record=True``
in one airspace, so it is cheap next to a sweep.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

from jaxuam.config import EnvLimits, EnvParams
from jaxuam.control.base import Controller
from jaxuam.evaluation.rollout import make_rollout


def record_episode(limits: EnvLimits, params: EnvParams, controller: Controller, key: jax.Array,
                   weights: Any = None) -> dict[str, np.ndarray]:
    """Fly one airspace (drawn from ``key``) for ``max_steps`` with ``controller``.

    Returns numpy arrays over time ``T = max_steps + 1`` (step 0 is the reset):
    ``pos``, ``vel`` (T, U, 2) in m and m/s, ``accel_mps2`` (T, U, 2) (the acceleration applied
    during the step that follows; zero after the end), ``status`` (T, U); and the static scene:
    ``origin``, ``dest``, ``static_pos``, ``ppz_pos`` with their ``*_active`` masks and
    ``*_radius_m`` radii, ``dyn_pos`` (T, D, 2) and the paths (``dyn_center``, ``dyn_axis``,
    ``dyn_half_path``); ``extent_m`` (east, north) and ``vertiports``
    (V, 2) m (a map's; none otherwise) and the map's ``name``.
    """
    return record_episodes(limits, params, controller, key[None], weights)[0]


def record_episodes(limits: EnvLimits, params: EnvParams, controller: Controller,
                    keys: jax.Array, weights: Any = None) -> list[dict[str, np.ndarray]]:
    """``record_episode`` of every airspace of ``keys`` (E, 2), flown in one batched call."""
    rollout = make_rollout(limits, controller, max_steps=int(params.physics.max_steps), record=True)
    flown = jax.device_get(rollout(keys, params, weights))
    return [_episode(limits, params, flown, e) for e in range(keys.shape[0])]


def _episode(limits: EnvLimits, params: EnvParams, flown: Any, e: int) -> dict[str, np.ndarray]:
    """Airspace ``e`` of a recorded batched rollout, as ``record_episode`` returns it."""
    s0 = jax.tree_util.tree_map(lambda x: x[e], flown.state)
    trace = {k: v[:, e] for k, v in flown.trace.items()}
    return {
        **trace,
        "origin": s0.origin, "dest": s0.dest,
        "static_pos": s0.static_pos, "static_active": s0.static_active,
        "dyn_active": s0.dyn_active, "dyn_center": s0.dyn_center, "dyn_axis": s0.dyn_axis,
        "dyn_half_path": s0.dyn_half_path,
        "ppz_pos": s0.ppz_pos, "ppz_active": s0.ppz_active,
        "dt_s": float(params.physics.dt_s),
        "area_m": float(limits.area_m),
        "ppz_safety_m": float(params.physics.ppz_safety_m),
        "static_radius_m": s0.static_radius_m, "ppz_radius_m": s0.ppz_radius_m,
        "extent_m": np.asarray(limits.extent_m, np.float64),
        "vertiports": np.asarray(() if limits.scene is None else limits.scene.vertiports,
                                 np.float64).reshape(-1, 2),
        "name": "" if limits.scene is None else limits.scene.name,
    }
