"""What a training run's airspaces are: one stage, or a mixture of stages, UAV counts and densities.

The mixtures themselves are stages (``jaxuam.airspace.stages``); this module makes them concrete
and draws their cells inside ``jit``. A mixture is a few *groups*; each group is a batch of
airspaces with one set of static limits (a single-UAV group does not pay for 20 UAV slots) and a
table of *cells*. Each cell is one kind
of airspace (a stage preset with scenario overrides) with a weight; every time an airspace of the
group resets it draws its next cell by the weights. All groups feed one replay buffer and one
policy, so the observation layout is the same everywhere. A single stage is a mixture of one
group of one cell (``mixture_of``).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxuam.airspace.stages import Cell, CellGroup, Mixture, get_stage, make_stage
from jaxuam.config import EnvLimits, EnvParams, limits_fields


@dataclass(frozen=True)
class BuiltGroup:
    """A group made concrete: limits, its cells' params stacked (M rows), weights, env count."""

    group: CellGroup
    limits: EnvLimits
    table: EnvParams
    weights: tuple[float, ...]
    n_envs: int

    @staticmethod
    def base_of(table: EnvParams) -> EnvParams:
        """Row 0 of ``table``: its physics, sensing and reward hold for every row (``build``)."""
        return jax.tree_util.tree_map(lambda x: x[0], table)


def mixture_of(stage: str) -> Mixture:
    """The mixture ``stage`` names, or a mixture of that one stage (``Stage.as_mixture``)."""
    return get_stage(stage).as_mixture()


def _union_limits(group: CellGroup, obs_layout: str) -> EnvLimits:
    """Limits that hold every cell of ``group``: the largest of each entity maximum.

    And the map its cells fly, if they fly one (all the same one).
    """
    fields = {"max_uavs": 1, "max_static": 0, "max_dynamic": 0, "max_ppz": 0}
    stage_limits = [make_stage(c.stage)[0] for c in group.cells]
    maps = {(limits.height_m, limits.scene) for limits in stage_limits}
    if len(maps) > 1:
        raise ValueError(f"the cells of group {group.name!r} fly different maps")
    (height_m, scene), = maps
    for cell in group.cells:
        limits, params = make_stage(cell.stage)
        given = dict(cell.scenario)
        for name in fields:
            count = "n_" + name[len("max_"):]
            wanted = int(given.get(count, getattr(params.scenario, count)))
            fields[name] = max(fields[name], getattr(limits, name), wanted)
    return EnvLimits(**fields, area_m=group.area_m, obs_layout=obs_layout, height_m=height_m,
                     scene=scene)


def is_solo(group: CellGroup, obs_layout: str) -> bool:
    """Whether every airspace of ``group`` holds one UAV (its limits have one UAV slot)."""
    return _union_limits(group, obs_layout).max_uavs == 1


def build(stage: str, obs_layout: str, n_envs: int, reward: str = "dot") -> tuple[BuiltGroup, ...]:
    """The groups of ``stage`` for a run of ``n_envs`` airspaces in ``obs_layout``.

    Raises ``ValueError`` for a cell that cannot be placed, or a mixture whose cells differ in
    physics, sensing or reward (they share one step).
    """
    groups = mixture_of(stage).groups
    shares = np.array([g.share for g in groups], float)
    counts = np.maximum(1, np.floor(n_envs * shares / shares.sum()).astype(int))
    counts[0] += n_envs - counts.sum()
    if counts[0] < 1:
        raise ValueError(f"{n_envs} airspaces cannot hold the {len(groups)} groups of {stage!r}")
    built = []
    for group, n in zip(groups, counts, strict=True):
        limits = _union_limits(group, obs_layout)
        rows = [make_stage(c.stage, reward=reward, limits_overrides=limits_fields(limits),
                           scenario_overrides=dict(c.scenario))[1] for c in group.cells]
        for row in rows[1:]:
            for part in ("physics", "sensing", "reward"):
                same = jax.tree_util.tree_map(lambda a, b: bool(np.all(a == b)),
                                              getattr(row, part), getattr(rows[0], part))
                if not all(jax.tree_util.tree_leaves(same)):
                    raise ValueError(f"the cells of group {group.name!r} differ in {part}")
        table = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *rows)
        built.append(BuiltGroup(group, limits, table, tuple(c.weight for c in group.cells), int(n)))
    return tuple(built)


def single_group(limits: EnvLimits, params: EnvParams, n_envs: int) -> BuiltGroup:
    """One group of one cell with the given limits and params (tests and custom stages)."""
    table = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], params)
    return BuiltGroup(CellGroup("custom", (Cell("custom"),)), limits, table, (1.0,), n_envs)


def pick(table: EnvParams, row: jax.Array) -> EnvParams:
    """Row ``row`` of a stacked params table (traced index)."""
    return jax.tree_util.tree_map(lambda x: x[row], table)


def draw_rows(key: jax.Array, weights: tuple[float, ...], n: int) -> jax.Array:
    """(n,) cells drawn by ``weights`` (all 0 for a one-cell group, without using ``key``)."""
    if len(weights) == 1:
        return jnp.zeros((n,), jnp.int32)
    p = jnp.asarray(weights) / sum(weights)
    return jax.random.choice(key, len(weights), (n,), p=p).astype(jnp.int32)


def cell_names(groups: tuple[BuiltGroup, ...]) -> tuple[str, ...]:
    """Every cell's name, group by group (the evaluation's columns)."""
    return tuple(c.name for g in groups for c in g.group.cells)
