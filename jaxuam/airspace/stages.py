"""The stage presets: a registry of named airspaces, and ``make_stage`` that builds one.

A ``Stage`` is one kind of airspace (limits and scenario fields over the defaults of
``jaxuam.config``) with its default training budget, or a *mixture* of such airspaces (a few
groups of cells drawn by weight; ``jaxuam.training.mixture`` builds and draws them). Every stage is
registered here with ``register_stage`` and looked up with ``get_stage``; a new stage is one
``register_stage`` call in this file plus its test. ``docs/design.md``, "Stages", says why each
stage is as it is.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from jaxuam import registry
from jaxuam.airspace.mapped import map_max_steps
from jaxuam.airspace.validation import validate
from jaxuam.config import (
    REWARD_KINDS,
    EnvLimits,
    EnvParams,
    Physics,
    RewardParams,
    Scenario,
    Sensing,
    as_float32,
)

Fields = tuple[tuple[str, Any], ...]
"""Field overrides as ``(name, value)`` pairs (hashable, unlike a dict)."""


@dataclass(frozen=True)
class Cell:
    """One kind of airspace of a mixture group: ``stage`` with ``scenario`` overrides, by ``weight``."""

    stage: str
    weight: float = 1.0
    scenario: Fields = ()
    label: str = ""

    @property
    def name(self) -> str:
        """The cell's name in metrics (the label, or the stage)."""
        return self.label or self.stage


@dataclass(frozen=True)
class CellGroup:
    """Airspaces that share static limits: ``share`` of a run's airspaces, and their cells.

    ``area_m`` is the side of the group's square airspace, metres (``EnvLimits.area_m``).
    """

    name: str
    cells: tuple[Cell, ...]
    share: float = 1.0
    area_m: float = EnvLimits.area_m


@dataclass(frozen=True)
class Mixture:
    """A mixture's groups, and the stages its final evaluation flies."""

    groups: tuple[CellGroup, ...]
    eval_stages: tuple[str, ...]


@dataclass(frozen=True)
class Stage:
    """One stage preset.

    Attributes:
        name: what ``--stage`` calls it.
        doc: where it comes from, in a line (the paper's section, or why it exists).
        limits: ``EnvLimits`` fields that differ from the defaults.
        scenario: ``Scenario`` fields that differ from the defaults.
        train_steps: default training budget, parallel steps per seed; ``None``: the stage is
            flown by evaluations only.
        mixture: for a mixture stage, its groups of cells (``limits`` and ``scenario`` are then
            unused: every cell names a stage of its own).
        target_success: the greedy success at which a run on the default budget stops early,
            once its in-loop evaluation holds it (``jaxuam.training.stopping``); ``None``: the
            run takes its whole budget.
    """

    name: str
    doc: str
    limits: Fields = ()
    scenario: Fields = ()
    train_steps: int | None = None
    mixture: Mixture | None = None
    target_success: float | None = None

    @property
    def trainable(self) -> bool:
        """Whether ``train.py`` trains on it."""
        return self.train_steps is not None

    def as_mixture(self) -> Mixture:
        """Its mixture; a single stage is a mixture of one group of one cell."""
        if self.mixture is not None:
            return self.mixture
        area_m = dict(self.limits).get("area_m", EnvLimits.area_m)
        return Mixture((CellGroup(self.name, (Cell(self.name),), area_m=area_m),), (self.name,))


STAGE_REGISTRY: dict[str, Stage] = {}
"""Every stage by name, in the order registered."""


def register_stage(stage: Stage) -> Stage:
    """Add ``stage`` to ``STAGE_REGISTRY``; ``ValueError`` for a taken name or a bad budget."""
    steps, target = stage.train_steps, stage.target_success
    if steps is not None and (isinstance(steps, bool) or not isinstance(steps, int) or steps < 1):
        raise ValueError(f"stage {stage.name!r}: train_steps must be an int >= 1 or None, got {steps!r}")
    if target is not None and not 0.0 <= target <= 1.0:
        raise ValueError(f"stage {stage.name!r}: target_success must be in [0, 1], got {target!r}")
    return registry.add(STAGE_REGISTRY, stage.name, stage, "stage")


def get_stage(name: str) -> Stage:
    """The stage registered as ``name``; ``ValueError`` naming every stage otherwise."""
    return registry.find(STAGE_REGISTRY, name, "stage")


def stage_names(*, trainable: bool | None = None, mixture: bool | None = None) -> tuple[str, ...]:
    """Registered stage names, optionally only the (non-)trainable or (non-)mixture ones."""
    return tuple(s.name for s in STAGE_REGISTRY.values()
                 if (trainable is None or s.trainable == trainable)
                 and (mixture is None or (s.mixture is not None) == mixture))


def make_stage(
    stage: str,
    *,
    reward: str = "dot",
    limits_overrides: Mapping[str, Any] | None = None,
    scenario_overrides: Mapping[str, Any] | None = None,
) -> tuple[EnvLimits, EnvParams]:
    """Build and validate the limits and params of a single (not mixture) stage.

    Args:
        stage: a registered stage (``stage_names(mixture=False)``).
        reward: ``"dot"`` (Eq. 7), ``"distance"`` (Eq. 6), ``"progress"`` or ``"route"`` (the
            environment's part: a time cost; ``jaxuam.training.shaping``) for the destination
            term (``REWARD_KINDS``).
        limits_overrides: fields of ``EnvLimits`` to change (e.g. ``{"max_uavs": 50}``).
        scenario_overrides: fields of ``Scenario`` to change (e.g. ``{"n_uavs": 20}``).

    Raises:
        ValueError: unknown stage or reward, a mixture, or an invalid or unplaceable configuration.
    """
    if reward not in REWARD_KINDS:
        raise ValueError(f"unknown reward {reward!r}; choose one of {', '.join(REWARD_KINDS)}")
    preset = get_stage(stage)
    if preset.mixture is not None:
        raise ValueError(f"{stage!r} is a mixture of stages, not one airspace; choose one of "
                         f"{', '.join(stage_names(mixture=False))}")
    limit_fields = {**dict(preset.limits), **(limits_overrides or {})}
    scenario_fields = {**dict(preset.scenario), **(scenario_overrides or {})}
    _reject_unknown("limits", limit_fields, EnvLimits)
    _reject_unknown("scenario", scenario_fields, Scenario)
    limits = EnvLimits(**limit_fields)
    physics = Physics()
    if limits.scene is not None:  # a map's episodes last as its trips need
        physics = physics.replace(max_steps=map_max_steps(limits.scene, physics))
    params = EnvParams(
        physics=physics,
        scenario=Scenario(**scenario_fields),
        # Positions are observed relative to the airspace's size, so that a policy trained in
        # 10 km x 10 km sees values in its training range in a larger airspace too.
        sensing=Sensing(position_scale_m=max(limits.extent_m)),
        reward=RewardParams(kind=REWARD_KINDS[reward]),
    )
    validate(limits, params)
    return limits, as_float32(params)


def _reject_unknown(what: str, fields: Mapping[str, Any], cls: type) -> None:
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(fields) - known)
    if unknown:
        raise ValueError(f"unknown {what} field(s) {unknown}; known: {sorted(known)}")


def _traffic(n: int, static: int, dynamic: int, weight: float) -> Cell:
    """A self-play traffic cell: ``n`` UAVs among uniformly placed obstacles."""
    return Cell("swarm", weight, (("n_uavs", n), ("n_static", static), ("n_dynamic", dynamic),
                                  ("uniform_placement", 1)), f"traffic_n{n}_s{static}_d{dynamic}")


# The targets are the learned pilot's (issue 19): free 99.5%, ppz 97%, dense 95%, traffic 98%.
register_stage(Stage("free", "paper, Training: environment without obstacles", train_steps=6_000,
                     target_success=0.995))
register_stage(Stage(
    "ppz", "paper, Training: 3 obstacles and 3 PPZs (the transfer source task)",
    limits=(("max_static", 3), ("max_ppz", 3)), scenario=(("n_static", 3), ("n_ppz", 3)),
    train_steps=40_000, target_success=0.97))
register_stage(Stage(
    "dense", "paper, Training: 18 static, 2 dynamic obstacles and 3 PPZs; the 18 obstacles spread "
    "wider (+-300 m) so that they form a field, not a single wall",
    limits=(("max_static", 18), ("max_dynamic", 2), ("max_ppz", 3)),
    scenario=(("n_static", 18), ("n_dynamic", 2), ("n_ppz", 3), ("static_lateral_m", 300.0)),
    train_steps=60_000, target_success=0.95))
register_stage(Stage(
    "crossing", "paper, Results scenario 1: one PPZ between origin and destination",
    limits=(("max_ppz", 1),),
    scenario=(("n_ppz", 1), ("ppz_t_lo", 0.4), ("ppz_t_hi", 0.6), ("ppz_lateral_m", 500.0))))
register_stage(Stage(
    "swarm", "paper, Results scenario 2: N UAVs, no PPZs, origins 900 m apart",
    limits=(("max_uavs", 20),), scenario=(("n_uavs", 10),), train_steps=10_000))
register_stage(Stage(
    "traffic", "scenario 2 with obstacles: where the capacity sweep's policy trained",
    limits=(("max_uavs", 10), ("max_static", 9), ("max_dynamic", 1)),
    scenario=(("n_uavs", 10), ("n_static", 9), ("n_dynamic", 1)), train_steps=10_000,
    target_success=0.98))
register_stage(Stage(
    "traffic40", "40 UAVs among 15 static and 2 dynamic obstacles placed uniformly: the capacity "
    "sweep's middle density at the traffic the learned pilot must keep its separation in",
    limits=(("max_uavs", 40), ("max_static", 15), ("max_dynamic", 2)),
    scenario=(("n_uavs", 40), ("n_static", 15), ("n_dynamic", 2), ("uniform_placement", 1)),
    train_steps=10_000, target_success=0.97))
SOLO_CELLS = (Cell("free", 0.5), Cell("ppz", 1.5), Cell("dense", 1.5), Cell("crossing", 0.5))
"""The single-UAV cells of both mixtures."""

TRAFFIC_CELLS = tuple(
    _traffic(n, s, d, 1.0) for n in (4, 10, 20) for s, d in ((0, 0), (15, 2), (30, 4), (45, 6))
) + (Cell("traffic", 1.0),)
"""The self-play traffic cells of both mixtures: 4, 10 and 20 UAVs at four uniform densities, the
densest above the capacity sweep's densest (30 static, 4 dynamic), and the ``traffic`` stage."""

EVAL_STAGES = ("free", "ppz", "dense", "crossing", "traffic")
"""What both mixtures evaluate."""

register_stage(Stage(
    "generalist", "the shipped pilot's mixture: the single-UAV stages, and self-play traffic at "
    "4, 10 and 20 UAVs among four uniform obstacle densities, the densest above the capacity "
    "sweep's densest (30 static, 4 dynamic)",
    train_steps=60_000,
    mixture=Mixture(
        groups=(CellGroup("solo", SOLO_CELLS, share=0.75),
                CellGroup("traffic", TRAFFIC_CELLS, share=0.25)),
        eval_stages=EVAL_STAGES,
    )))

def _solo_and_traffic() -> tuple[CellGroup, CellGroup]:
    """The generalist's groups at the denser mixtures' shares: 0.625 solo, 0.25 traffic."""
    return CellGroup("solo", SOLO_CELLS, share=0.625), CellGroup("traffic", TRAFFIC_CELLS,
                                                                 share=0.25)


def _dense_traffic(densities: tuple[tuple[int, int], ...], share: float,
                   extra: tuple[Cell, ...] = ()) -> CellGroup:
    """Self-play traffic of 40 and 64 UAVs at ``densities`` ((static, dynamic) obstacles)."""
    return CellGroup("dense_traffic", tuple(
        _traffic(n, st, dy, 1.0) for n in (40, 64) for st, dy in densities) + extra, share=share)


register_stage(Stage(
    "pilot", "the generalist's mixture with traffic denser than the capacity sweep's (self-play up "
    "to 64 UAVs in 10 km x 10 km and 100 in 15 km x 15 km, training denser than testing: Groot, "
    "Ellerbroek and Hoekstra 2024)",
    train_steps=60_000,
    mixture=Mixture(
        groups=(
            *_solo_and_traffic(),
            _dense_traffic(((15, 2), (30, 4), (45, 6)), share=0.09375),
            CellGroup("city", tuple(
                _traffic(100, s, d, 1.0) for s, d in ((34, 4), (68, 9))
            ), share=0.03125, area_m=15_000.0),
        ),
        eval_stages=EVAL_STAGES,
    )))

register_stage(Stage(
    "separation", "the generalist's mixture with an eighth of its airspaces in traffic of 40 and "
    "64 UAVs at the capacity sweep's three densities (and the traffic40 stage), where the pilot "
    "must keep its separation; evaluated on traffic40 too",
    train_steps=60_000,
    mixture=Mixture(
        groups=(
            *_solo_and_traffic(),
            _dense_traffic(((0, 0), (15, 2), (30, 4)), share=0.125,
                           extra=(Cell("traffic40", 1.0),)),
        ),
        eval_stages=(*EVAL_STAGES, "traffic40"),
    )))

STAGES = stage_names(mixture=False)
"""The built-in single stages (``docs/design.md``, "Stages"); the registry may hold more."""
