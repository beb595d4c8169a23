"""Greedy evaluation inside the jitted training program: fixed episodes of every cell of the mix.

Every ``eval_every`` chunks the current greedy policy flies the same airspaces of every cell of
every group (the rollout engine, vmapped, one ``while_loop`` per group): ``episodes`` of each, or
more where ``flights`` asks for more UAV flights than that (a single-UAV cell needs many
airspaces for a narrow interval, a cell of 40 UAVs few). The success share of each cell goes to
``metrics.csv`` as ``eval_<cell>``. Two summaries, either of which keeps a policy
(``TrainConfig.keep_by``):

- the *score* (``eval_score``): the mean over the groups of the mean success over each group's
  cells, so a group's many traffic cells weigh as much as the single-UAV stages together;
- the *margin* (``eval_margin``): over the cells that are a registered stage with a
  ``target_success``, the lowest of (the lower end of the 95% interval of its success, by
  airspace as ``evaluation.intervals.share_interval`` makes it, less that target): the policy
  kept is the one whose weakest stage stands surest above (or least below) its target, so a
  gain in traffic does not buy a loss on obstacles, and one lucky draw of a noisy stage lifts
  it by less than its interval (``docs/training.md``, "A kept policy that the noise cannot
  pick").

The best policy by the chosen summary is kept beside the last one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxuam.agents.networks import PolicyNet
from jaxuam.airspace.stages import Cell, get_stage
from jaxuam.airspace.state import ABSENT
from jaxuam.config import EnvLimits, EnvParams
from jaxuam.control.policy import PolicyController
from jaxuam.evaluation.compaction import COMPACT_FACTORS
from jaxuam.evaluation.intervals import Z95
from jaxuam.evaluation.rollout import fly
from jaxuam.evaluation.tally import ended
from jaxuam.training.mixture import BuiltGroup

KEEP_BY = ("score", "margin")
"""The summaries of an evaluation that can keep a policy (``TrainConfig.keep_by``)."""

EVAL_SEED_OFFSET = 20_000
"""The in-loop evaluation's episodes are drawn from seed ``config.seed + EVAL_SEED_OFFSET``."""


@dataclass(frozen=True)
class GroupEval:
    """One group's evaluation episodes: their airspaces' cells, and each cell's target.

    ``targets`` (one per cell): the success the cell's stage aims for, NaN for a cell that is
    not a registered stage with a target (a self-play traffic cell).
    """

    limits: EnvLimits
    keys: jax.Array
    params: EnvParams
    cell_of_episode: np.ndarray
    cells: tuple[str, ...]
    targets: np.ndarray


@dataclass(frozen=True)
class EvalSet:
    """The evaluation episodes of every group, the policy network, and when to evaluate."""

    groups: tuple[GroupEval, ...]
    net: PolicyNet
    last_chunk: int

    @property
    def cells(self) -> tuple[str, ...]:
        """Every cell's name, group by group."""
        return tuple(c for g in self.groups for c in g.cells)

    @property
    def keys(self) -> tuple[str, ...]:
        """The metric keys the evaluation returns."""
        return ("eval_score", "eval_margin", "eval_collided", *(f"eval_{c}" for c in self.cells))

    def skipped(self) -> dict:
        """The metrics of a chunk without evaluation: NaN everywhere (a margin may be < 0)."""
        return {k: jnp.full((), jnp.nan) for k in self.keys}


def airspaces_per_cell(g: BuiltGroup, episodes: int, flights: int) -> np.ndarray:
    """Each cell's evaluation airspaces: ``episodes``, or enough for ``flights`` UAV flights."""
    n_uavs = np.asarray(g.table.scenario.n_uavs, np.int64)
    return np.maximum(episodes, -(-flights // np.maximum(n_uavs, 1)))


def cell_target(cell: Cell) -> float:
    """The success ``cell`` aims for, NaN for none.

    Its stage's ``target_success`` if the cell is that stage as registered (no scenario
    overrides): a self-play traffic cell aims for none.
    """
    target = None if cell.scenario else get_stage(cell.stage).target_success
    return math.nan if target is None else float(target)


def _episode_params(g: BuiltGroup, counts: np.ndarray) -> tuple[EnvParams, np.ndarray]:
    """Per-episode scenario leaves (cell ``i`` repeated ``counts[i]`` times); the rest shared."""
    cell_of = np.repeat(np.arange(len(g.weights)), counts)
    base = g.base_of(g.table)
    scenario = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[cell_of], g.table.scenario)
    return base.replace(scenario=scenario), cell_of


def make_eval_set(groups: tuple[BuiltGroup, ...], net: PolicyNet, episodes: int, seed: int,
                  last_chunk: int, flights: int = 0) -> EvalSet:
    """Fixed airspaces of every cell, drawn from ``seed + EVAL_SEED_OFFSET``.

    Each cell flies ``airspaces_per_cell(episodes, flights)`` of them.
    """
    key = jax.random.PRNGKey(seed + EVAL_SEED_OFFSET)
    out = []
    for i, g in enumerate(groups):
        params, cell_of = _episode_params(g, airspaces_per_cell(g, episodes, flights))
        keys = jax.random.split(jax.random.fold_in(key, i), len(cell_of))
        out.append(GroupEval(g.limits, keys, params, cell_of, tuple(c.name for c in g.group.cells),
                             np.array([cell_target(c) for c in g.group.cells])))
    return EvalSet(tuple(out), net, last_chunk)


def share_lower_bound(hits: jax.Array, trials: jax.Array, seg: jax.Array, n: int,
                      z: float = Z95) -> jax.Array:
    """(n,) lower ends of each segment's 95% interval of ``sum(hits) / sum(trials)``.

    The jitted form of ``evaluation.intervals.share_interval``'s lower end: Wilson's interval on
    the trials over the design effect (the between-airspace variance over the binomial one, at
    least 1). ``hits``, ``trials``: per airspace; ``seg``: each airspace's segment (cell).
    """
    total = jax.ops.segment_sum(trials, seg, n)
    k = jax.ops.segment_sum((trials > 0).astype(jnp.float32), seg, n)
    p = jax.ops.segment_sum(hits, seg, n) / jnp.maximum(total, 1.0)
    resid = hits - p[seg] * trials
    cluster_var = (k / jnp.maximum(k - 1.0, 1.0) * jax.ops.segment_sum(resid * resid, seg, n)
                   / jnp.maximum(total * total, 1.0))
    unit_var = jnp.where(total > 1.0, p * (1.0 - p) / jnp.maximum(total - 1.0, 1.0), 0.0)
    measurable = (k >= 2) & (unit_var > 0.0)
    deff = jnp.where(measurable, jnp.maximum(1.0, cluster_var / jnp.where(measurable, unit_var, 1.0)),
                     1.0)
    n_eff = jnp.maximum(total / deff, 1e-9)
    denom = 1.0 + z * z / n_eff
    centre = (p + z * z / (2.0 * n_eff)) / denom
    half = z * jnp.sqrt(p * (1.0 - p) / n_eff + z * z / (4.0 * n_eff * n_eff)) / denom
    return jnp.where((p <= 0.0) | (total <= 0.0), 0.0, jnp.maximum(0.0, centre - half))


def evaluate_greedy(evals: EvalSet, policy: dict) -> dict:
    """Fly the greedy ``policy`` on every evaluation episode; the metrics of ``EvalSet.keys``."""
    controller = PolicyController(evals.net)
    out, group_means, margins, collided, flights = {}, [], [], 0.0, 0.0
    for g in evals.groups:
        flown = fly(g.limits, controller, policy, g.keys, g.params, compact=COMPACT_FACTORS)
        status = flown.state.status
        active = jnp.sum(status != ABSENT, axis=1).astype(jnp.float32)
        arrived = jnp.sum(ended(status, "success"), axis=1).astype(jnp.float32)
        seg = jnp.asarray(g.cell_of_episode)
        per_cell = (jax.ops.segment_sum(arrived, seg, len(g.cells))
                    / jnp.maximum(jax.ops.segment_sum(active, seg, len(g.cells)), 1.0))
        out.update({f"eval_{c}": per_cell[i] for i, c in enumerate(g.cells)})
        group_means.append(jnp.mean(per_cell))
        aimed = np.flatnonzero(~np.isnan(g.targets))
        if aimed.size:
            low = share_lower_bound(arrived, active, seg, len(g.cells))
            margins.append(jnp.min(low[aimed] - jnp.asarray(g.targets[aimed], jnp.float32)))
        collided += jnp.sum(ended(status, "collision")).astype(jnp.float32)
        flights += jnp.sum(active)
    score = jnp.mean(jnp.stack(group_means))
    margin = jnp.min(jnp.stack(margins)) if margins else score  # no target: the score
    return {"eval_score": score, "eval_margin": margin,
            "eval_collided": collided / jnp.maximum(flights, 1.0), **out}
