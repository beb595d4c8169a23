"""One episode of a sweep cell, recorded step by step for every controller of the sweep."""

from __future__ import annotations

import numpy as np

from jaxuam.config import EnvLimits, EnvParams
from jaxuam.control import make_controller
from jaxuam.evaluation.trajectory import record_episode
from jaxuam.sweep.batch import episode_key
from jaxuam.sweep.spec import Density, SweepSpec, base_params, split_controller


def cell_setup(spec: SweepSpec, density: Density, n: int) -> tuple[EnvLimits, EnvParams]:
    """The limits (the cell's UAV class) and params a cell of ``n`` UAVs at ``density`` flies."""
    params = base_params(spec)
    sc = params.scenario.replace(n_uavs=np.int32(n), n_static=np.int32(density.static),
                                 n_dynamic=np.int32(density.dynamic), n_ppz=np.int32(density.ppz))
    return spec.class_limits(spec.uav_class(n)), params.replace(scenario=sc)


def record_cell(spec: SweepSpec, density: Density, n: int, episode: int,
                policies: dict) -> dict[str, dict]:
    """Every controller's recorded flight of episode ``episode`` of cell (``density``, ``n``).

    The airspace the sweep flies for that cell and episode (``batch.episode_key``), in the
    cell's UAV class. ``policies``: the loaded policies by controller label
    (``sweep.cli.load_policies``). Returns ``evaluation.trajectory`` dicts by label.
    """
    limits, params = cell_setup(spec, density, n)
    key = episode_key(spec.seed, n, density, episode)
    out = {}
    for label in spec.controllers:
        controller, weights = make_controller(split_controller(label)[0], policies.get(label))
        print(f"recording {label} ...", flush=True)
        out[label] = record_episode(limits, params, controller, key, weights)
    return out
