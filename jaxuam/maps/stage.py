"""The airspace of a map: its limits and params (as ``make_stage`` builds a stage's), its stage."""

from __future__ import annotations

from pathlib import Path

from jaxuam.airspace.stages import STAGE_REGISTRY, Stage, make_stage, register_stage
from jaxuam.config import EnvLimits, EnvParams
from jaxuam.maps.geojson import AirspaceMap, read_map

MAP_BASE_STAGE = "swarm"
"""The stage whose scenario a map's airspace starts from (scenario 2: N UAVs in traffic)."""


def map_stage(m: AirspaceMap, n_uavs: int, *, max_uavs: int | None = None,
              extra: tuple[int, int, int] = (0, 0, 0), uniform: bool = True, reward: str = "dot",
              obs_layout: str = "paper") -> tuple[EnvLimits, EnvParams]:
    """Validated limits and params of ``n_uavs`` UAVs flying between ``m``'s vertiports.

    Args:
        m: the map.
        n_uavs: UAVs per airspace; ``max_uavs`` their slots (default ``n_uavs``).
        extra: random (static obstacles, dynamic obstacles, PPZs) drawn on top of the map's.
        uniform: the random ones uniformly over the airspace (else along the UAVs' trips).
        reward, obs_layout: as for ``make_stage``.
    """
    scene = m.scene()
    s, d, p = extra
    limits = {"max_uavs": max_uavs or n_uavs, "max_static": len(scene.static) + s,
              "max_dynamic": len(scene.dyn_a) + d, "max_ppz": len(scene.ppz) + p,
              "area_m": m.width_m, "height_m": m.height_m, "scene": scene,
              "obs_layout": obs_layout}
    scenario = {"n_uavs": n_uavs, "n_static": s, "n_dynamic": d, "n_ppz": p,
                "uniform_placement": int(uniform)}
    return make_stage(MAP_BASE_STAGE, reward=reward, limits_overrides=limits,
                      scenario_overrides=scenario)


MAP_TRAIN_STEPS = 10_000
"""Default training budget on a map, parallel steps (the ``swarm`` stage's)."""


def map_stage_name(path: str, n_uavs: int) -> str:
    """The registered name of ``n_uavs`` UAVs on the map at ``path``: ``map-<file stem>-<n>``."""
    return f"map-{Path(path).stem}-{n_uavs}"


def map_stage_uavs(name: str) -> int:
    """The UAV count of a map stage's ``name`` (``map_stage_name``'s inverse part)."""
    return int(name.rsplit("-", 1)[-1])


def register_map_stage(path: str, n_uavs: int) -> str:
    """Register the stage of ``n_uavs`` UAVs on the map at ``path``; returns its name.

    So that training, in-loop evaluation and ``--evaluate`` fly a map as any stage. Registering
    the same map and N again is a no-op; ``MapError`` for a bad file, ``ValueError`` for a name
    taken by another map.
    """
    m = read_map(path)
    limits, _ = map_stage(m, n_uavs)  # validates N on this map
    fields = tuple((f, getattr(limits, f)) for f in ("max_uavs", "max_static", "max_dynamic",
                                                    "max_ppz", "area_m", "height_m", "scene"))
    stage = Stage(map_stage_name(path, n_uavs), f"{n_uavs} UAVs on the map {path}", limits=fields,
                  scenario=(("n_uavs", n_uavs), ("n_static", 0), ("n_dynamic", 0), ("n_ppz", 0)),
                  train_steps=MAP_TRAIN_STEPS)
    known = STAGE_REGISTRY.get(stage.name)
    if known is None:
        register_stage(stage)
    elif known.limits != stage.limits:
        raise ValueError(f"stage {stage.name!r} is registered for another map; rename {path}")
    return stage.name
