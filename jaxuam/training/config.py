"""One training run's configuration: a frozen, validated dataclass that round-trips through JSON."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from jaxuam.agents.ddpg import DDPGConfig
from jaxuam.airspace.stages import get_stage, stage_names
from jaxuam.config import REWARD_KINDS
from jaxuam.layouts import get_layout
from jaxuam.training.inloop_eval import KEEP_BY
from jaxuam.training.mixture import is_solo, mixture_of
from jaxuam.training.presets import PRESET_LAYOUTS, PRESET_REWARDS, PRESETS
from jaxuam.training.separation_cost import has_uav_slots

MAX_SEPARATION_COST = 1000.0
"""The largest ``los_cost`` / ``conflict_cost``, reward per step: 20 times a collision's -50. More
drowns every other term, and near 1e38 it is infinite in float32, where the loop computes."""


@dataclass(frozen=True)
class TrainConfig:
    """One training run (all static). Its defaults are ``train.py``'s.

    Attributes:
        stage: stage preset or mixture to train on (a trainable stage of
            ``jaxuam.airspace.stages``).
        reward: destination term, "dot" (Eq. 7), "distance" (Eq. 6), "progress" or "route"
            (progress along the planner's route, ``training.shaping``;
            ``jaxuam.config.REWARD_KINDS``; from ``preset`` unless given,
            ``presets.PRESET_REWARDS``).
        preset: "default" or "paper" (the learner's hyper-parameters, ``PRESETS``).
        n_envs: airspaces stepped in parallel per seed.
        steps: parallel environment steps per seed (each steps all ``n_envs`` airspaces).
        chunk_steps: parallel steps per jitted chunk (one log row and checkpoint each).
        learning_starts: transitions in the buffer before updates begin.
        seeds: seeds trained at once (lanes); ``seed`` is the first.
        eval_episodes: greedy evaluation episodes per seed at the end (per stage of a mixture).
        obs_layout: observation layout (``jaxuam.layouts.OBS_LAYOUTS``; from ``preset``
            unless given, ``presets.PRESET_LAYOUTS``).
        eval_every: chunks between two evaluations inside the training program (0: none); the
            best-scoring policy is kept beside the last (``training.inloop_eval``).
        eval_during: episodes (airspaces) per cell of those evaluations, at least.
        eval_flights: UAV flights per cell of those evaluations, at least: a cell of ``n`` UAVs
            flies ``max(eval_during, ceil(eval_flights / n))`` airspaces (0: ``eval_during``).
        keep_by: which summary of those evaluations keeps a policy: "score" (mean success) or
            "margin" (the weakest targeted stage's lower bound over its target;
            ``training.inloop_eval.KEEP_BY``).
        checkpoint_every_s: seconds between two checkpoints (0: after every chunk); the last
            chunk is always saved. A checkpoint holds the replay buffer (hundreds of MB), so
            writing one after every chunk can cost more than the chunk.
        ddpg: learner hyper-parameters (from ``preset`` unless given).
        target: stop once the in-loop evaluation of every lane holds this success
            (``jaxuam.training.stopping``); ``None``: train every step. ``for_stage`` gives a run
            on its stage's default budget the stage's ``target_success``.
        map_path: the map file of a map's stage (``jaxuam.maps.stage.register_map_stage``),
            so that a resumed run registers it again; ``None`` for a built-in stage.
            ``map_sha256``: the SHA-256 of its bytes when the run started (a resumed run refuses
            a changed file); ``map_projection_error_m``: its projection's largest distance error,
            metres.
    """

    stage: str = "free"
    reward: str = PRESET_REWARDS["default"]
    preset: str = "default"
    n_envs: int = 64
    steps: int = get_stage("free").train_steps
    chunk_steps: int = 250
    learning_starts: int = 2_000
    seeds: int = 1
    seed: int = 0
    eval_episodes: int = 1000
    obs_layout: str = PRESET_LAYOUTS["default"]
    eval_every: int = 4
    eval_during: int = 32
    eval_flights: int = 0
    keep_by: str = KEEP_BY[0]
    checkpoint_every_s: float = 60.0
    ddpg: DDPGConfig = field(default_factory=lambda: PRESETS["default"])
    target: float | None = get_stage("free").target_success
    map_path: str | None = None
    map_sha256: str | None = None
    map_projection_error_m: float | None = None
    los_cost: float = 0.0
    conflict_cost: float = 0.0

    def __post_init__(self) -> None:
        choices = {"stage": stage_names(trainable=True), "reward": tuple(REWARD_KINDS),
                   "preset": tuple(PRESETS), "keep_by": KEEP_BY}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {', '.join(allowed)}, got "
                                 f"{getattr(self, name)!r}")
        for name in ("n_envs", "steps", "chunk_steps", "seeds", "eval_episodes", "eval_during"):
            _check_int(name, getattr(self, name), 1)
        _check_int("learning_starts", self.learning_starts, 0)
        _check_int("eval_every", self.eval_every, 0)
        _check_int("eval_flights", self.eval_flights, 0)
        value = self.checkpoint_every_s
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0:
            raise ValueError(f"checkpoint_every_s must be a number >= 0, got {value!r}")
        layout = get_layout(self.obs_layout)
        _check_int("seed", self.seed, 0)
        self._check_separation(layout)
        t = self.target
        if t is not None and (isinstance(t, bool) or not isinstance(t, (int, float))
                              or not 0.0 <= t <= 1.0):
            raise ValueError(f"target must be a success rate in [0, 1] or None, got {t!r}")
        if not isinstance(self.ddpg, DDPGConfig):
            raise ValueError(f"ddpg must be a DDPGConfig, got {type(self.ddpg).__name__}")
        if self.ddpg.actor_freeze_steps >= self.steps:
            raise ValueError(f"actor_freeze_steps {self.ddpg.actor_freeze_steps:,} is not below "
                             f"the run's {self.steps:,} steps: the actor would never move")

    def _check_separation(self, layout) -> None:
        for name in ("los_cost", "conflict_cost"):
            value = getattr(self, name)
            if (isinstance(value, bool) or not isinstance(value, (int, float))
                    or not 0.0 <= value <= MAX_SEPARATION_COST):
                raise ValueError(f"{name} must be a number in [0, {MAX_SEPARATION_COST:g}], got "
                                 f"{value!r}")
        if (self.los_cost or self.conflict_cost) and not has_uav_slots(layout):
            raise ValueError(f"the separation cost reads other UAVs from the radar's slots; the "
                             f"{self.obs_layout!r} layout has none (use radar or route)")
        if (self.los_cost or self.conflict_cost) and all(
                is_solo(g, self.obs_layout) for g in mixture_of(self.stage).groups):
            raise ValueError(f"the separation cost is paid for other UAVs; {self.stage!r} flies "
                             "one UAV per airspace (train a stage with traffic)")
        if self.ddpg.solo_share and len({is_solo(g, self.obs_layout)
                                         for g in mixture_of(self.stage).groups}) < 2:
            raise ValueError(f"solo_share splits the replay between single-UAV airspaces and the "
                             f"others; {self.stage!r} has one kind (train a mixture of both)")
        if self.ddpg.teacher_where == "alone" and not has_uav_slots(layout):
            raise ValueError(f"teacher_where 'alone' reads other UAVs from the radar's slots; the "
                             f"{self.obs_layout!r} layout has none (use radar or route)")

    @staticmethod
    def for_stage(stage: str, steps: int | None = None, target: float | None | str = "stage",
                  **fields) -> TrainConfig:
        """A config for ``stage`` with its default budget (``Stage.train_steps``) unless ``steps``.

        ``target="stage"``: on the default budget, with the in-loop evaluation on, the stage's
        ``target_success`` (else none); a number or ``None`` is taken as given. ``preset`` picks
        ``ddpg``, ``obs_layout`` and ``reward`` unless given; a chunk is never longer than the run.
        ``ValueError`` for a stage that is not trainable.
        """
        preset_stage = get_stage(stage)
        if not preset_stage.trainable:
            raise ValueError(f"stage {stage!r} is for evaluation only; training stages are "
                             f"{', '.join(stage_names(trainable=True))}")
        if target == "stage":
            evaluated = fields.get("eval_every", TrainConfig.eval_every) > 0
            target = preset_stage.target_success if steps is None and evaluated else None
        steps = preset_stage.train_steps if steps is None else steps
        preset = fields.get("preset", TrainConfig.preset)
        fields.setdefault("ddpg", PRESETS.get(preset, PRESETS["default"]))
        if fields.get("obs_layout") is None:
            fields["obs_layout"] = PRESET_LAYOUTS.get(preset, PRESET_LAYOUTS["default"])
        if fields.get("reward") is None:
            fields["reward"] = PRESET_REWARDS.get(preset, PRESET_REWARDS["default"])
        chunk = min(fields.pop("chunk_steps", TrainConfig.chunk_steps), steps)
        return TrainConfig(stage=stage, steps=steps, chunk_steps=chunk, target=target, **fields)

    def replace(self, **changes) -> TrainConfig:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def to_json(self) -> dict:
        """A JSON-ready dict of every field."""
        d = dataclasses.asdict(self)
        d["ddpg"]["hidden"] = list(self.ddpg.hidden)
        return d

    @staticmethod
    def from_json(d: dict) -> TrainConfig:
        """Inverse of ``to_json``; ``ValueError`` or ``TypeError`` for a malformed dict.

        Configs written before ``updates_per_step`` moved into the learner's hyper-parameters
        hold it at the top level; it is moved. Configs written before observation layouts and
        the in-loop evaluation were all trained on the paper's layout without one; configs
        written before early stopping had no target.
        """
        d = dict(d)
        if d.get("map_path"):  # a map's stage: registered again from its file
            from jaxuam.maps.stage import map_stage_uavs, register_map_stage

            register_map_stage(d["map_path"], map_stage_uavs(str(d["stage"])))
        d.setdefault("obs_layout", "paper")
        d.setdefault("eval_every", 0)
        d.setdefault("target", None)
        ddpg = dict(d.pop("ddpg"))
        if "updates_per_step" in d:
            ddpg.setdefault("updates_per_step", d.pop("updates_per_step"))
        ddpg["hidden"] = tuple(ddpg["hidden"])
        return TrainConfig(ddpg=DDPGConfig(**ddpg), **d)


def _check_int(name: str, value: object, lo: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        raise ValueError(f"{name} must be an integer >= {lo}, got {value!r}")
