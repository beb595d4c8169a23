"""What a command will cost before it runs: memory and seconds estimated from array shapes.

The trainer, the evaluation and the capacity sweep describe their work as shapes (limits,
airspace counts, network widths) and ask this module; every calibration constant is here, each
with the measurement it comes from. Seconds are for the reference machine, scaled by how fast this
one is as loaded now (``jaxuam.runtime.speed.slowdown``). ``benchmarks/bench_estimate.py`` compares an
estimate with the run.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from jaxuam.agents.ddpg import DDPGConfig
from jaxuam.agents.networks import NetSpec
from jaxuam.config import ACTION_SIZE, EnvLimits
from jaxuam.errors import TooLargeError
from jaxuam.host import MEMORY_SHARE, available_memory_bytes
from jaxuam.runtime.speed import slowdown

JAX_BASE_BYTES = 1.5 * 2**30
"""Memory of JAX and the compiler beside the arrays, for memory estimates."""

STEPS_PER_FLIGHT_ESTIMATE = 250
"""Loop steps a UAV flight takes on average, for time estimates (trips of 4-13 km at up to
70 m/s, and some hovering until the 800-step time-out)."""

PAIR_CHECKS_PER_S = 2.0e7
"""UAV-entity checks per second per CPU device on the reference machine, for time estimates of
flying (``step_checks``). Calibrated on the sweeps of N = 1..20 and 1..64 with every controller
(estimates 169 s and 2081 s against 190 s and 1926 s run)."""

CHECKS_PER_UAV = 8
"""UAV-entity checks of one UAV-step beside its entities: own dynamics, sensing and reward."""

HELD_COPIES = 2
"""Copies of a UAV class's airspaces (state and log) a sweep holds while the class flies (the
shared reset and the flying slice's carry). Before the UAV classes, the sweep of N = 1..64
peaked at about 6.8 GB RSS with one copy estimated at 4.7 GiB in all. A class flown with UAV
stages holds one more copy per stage, ``1/f`` of it for the stage of ``1/f`` of the slots
(``uav_stage_copies``): with them the same sweep peaked at 8.7 GB (commit 0babb16)."""

UAV_STAGE_WORK = 0.77
"""The work of a UAV class flown with UAV stages (``jaxuam.evaluation.compaction``), against the
same class at full width: the sweep of N = 1..64 ran 763.7 s with them (its classes of 32 and 64
slots) against 986.4 s without, so the compacted classes alone gained more."""

EVAL_COMPILE_S = 4.0
"""Seconds to compile the greedy evaluation of one stage on the reference machine:
``train.py --stage free`` spends 5 s in its final evaluation of 1000 episodes."""

UAV_STEP_S = 40e-6
"""Seconds per UAV-step of training per entity it checks against (about 1 + others / 10);
measured on the free stage (``benchmarks/bench_train.py``)."""

TEACHER_STEP_FACTOR = 0.6
"""A training step with the planner as teacher (``jaxuam.training.teacher``) costs this much more
per UAV-step: its action took 0.068 ms against the step's 0.106 ms for one ``dense`` airspace
(8 airspaces in one jitted call, median of 5). A route, planned once per episode, is left out."""

UPDATE_FLOP_RATE = 4.7e10
"""FLOP/s of a scanned DDPG update on the reference machine (``benchmarks/bench_train.py``)."""

SETUP_S_PER_GROUP = 10.0
"""Seconds of a training command before its first chunk runs, per group of airspaces
(``training.mixture``), compilation of the chunk apart: imports, building the groups, compiling
and running the first state. Reference machine: ``train.py --stage free`` and ``--stage ppz``
(one group) 10.5 s and 10.8 s, ``--stage generalist`` (two) 22 s."""

CHUNK_COMPILE_S_PER_GROUP = 22.0
"""Seconds to compile the training chunk, per group of airspaces it steps: its first chunk's
time less a later one's. Reference machine: free 18 s, ppz 23 s, generalist 53 s (two groups)."""


GRID_CHECK_COST = 3.0
"""A UAV-candidate check through a neighbour grid costs this many dense checks (the gathers and
the grid's sort; ``benchmarks/bench_scaling.py``)."""


def entity_slots(limits: EnvLimits) -> int:
    """Entity slots of one airspace a UAV is checked against: UAVs, obstacles and PPZs."""
    return limits.max_uavs + limits.max_static + limits.max_dynamic + limits.max_ppz


def checked_entities(limits: EnvLimits, n_entities: int | None = None) -> float:
    """Dense-check equivalents of the entities one UAV of ``limits`` is checked against.

    ``n_entities`` (default every slot) with dense pairs; with neighbour grids, the far grid's
    candidates and the PPZs, at ``GRID_CHECK_COST`` each, where that is fewer.
    """
    n = entity_slots(limits) if n_entities is None else n_entities
    grids = limits.neighbours
    if grids is None:
        return n
    return min(n, GRID_CHECK_COST * (3 * grids.far_slots + limits.max_ppz))


def step_checks(n_uavs: int, n_entities: float) -> float:
    """UAV-entity checks of one step of an airspace of ``n_uavs`` UAVs among ``n_entities``."""
    return n_uavs * (n_entities + CHECKS_PER_UAV)


def flying(limits: EnvLimits, n_airspaces: float, at_once: float, work: float | None = None,
           ) -> tuple[float, float]:
    """(bytes, seconds) to fly ``n_airspaces`` airspaces, ``at_once`` of them per step.

    Memory: every airspace's state and log, the pairwise temporaries of ``at_once`` airspaces'
    step, and ``JAX_BASE_BYTES``. ``work``: the ``step_checks`` of one step summed over the
    airspaces (default: every airspace full). Compilation is not included.
    """
    u, k = limits.max_uavs, entity_slots(limits)
    if limits.neighbours is None:
        pair_log = 6 * u * u  # 2 bools and a float per pair
    else:  # the last step's state and the open LoS events
        pair_log = 4 * u * (5 + 2 * limits.neighbours.los_slots)
    per_airspace = 4 * (24 * u + 8 * k) + pair_log
    need = n_airspaces * per_airspace + at_once * 48 * u * checked_entities(limits) + JAX_BASE_BYTES
    work = n_airspaces * step_checks(u, checked_entities(limits)) if work is None else work
    return need, slowdown() * work * STEPS_PER_FLIGHT_ESTIMATE / PAIR_CHECKS_PER_S


def evaluation(limits: EnvLimits, episodes: int, runs: int = 1) -> tuple[float, float]:
    """(bytes, seconds) of ``runs`` greedy evaluations of ``episodes`` airspaces each, compiled once.

    On a map the compilation is a sweep slice's (its reset and one loop of the pilot).
    """
    need, fly_s = flying(limits, episodes, episodes)
    compile_s = EVAL_COMPILE_S
    if limits.scene is not None:
        sc = limits.scene
        compile_s = SWEEP_RESET_COMPILE_S + sweep_loop_compile_s(
            "ddpg", len(sc.static) + len(sc.dyn_a) + len(sc.ppz))
    return need, slowdown() * compile_s + runs * fly_s


def uav_stage_copies(uav_factors: Sequence[int]) -> float:
    """Copies of a class's airspaces its UAV stages hold beside ``HELD_COPIES``: ``1/f`` each."""
    return sum(1.0 / f for f in uav_factors)


SWEEP_RUNTIME_BYTES = 0.45e9
"""Resident memory of a sweep's process beside its programs and arrays: Python, JAX, numpy,
matplotlib (0.43-0.49 GiB after the first program of the 50 km sweep, ``--n 1..64`` and the
example city; docs/benchmarks.md, "The memory estimate against the peak")."""

SWEEP_LOOP_BYTES = 31e6
"""Resident memory of one loop of a sweep program compiled in this process, the compiler's
high-water mark included (a reset counts one loop; a flight one per stage it flies,
``compaction``). The largest measured per loop, from the peak after each program
(``sweep.json``'s ``programs``): the 50 km sweep's class of 750 slots (five loops per flight),
31 loops from 0.49 to 1.39 GiB; its class of 1,500, 31 loops from 1.39 to 2.08 GiB; the default
sweep, 14 loops in 1.10 GiB with the process and its airspaces; the small example city, 21 loops
in 0.77 GiB. An upper bound where the programs are small."""

LOADED_LOOP_SHARE = 0.5
"""A loop loaded from the program cache holds this share of ``SWEEP_LOOP_BYTES``: ``--n 1..64``
peaked at 2.08 GiB after compiling its 28 programs and at 1.42 GiB after loading 20 of them."""


def sweep(classes: Sequence[tuple[EnvLimits, int, float, float, Sequence[int]]], n_devices: int,
          programs: Sequence[tuple[int, bool]] = ()) -> tuple[float, float]:
    """(bytes, seconds) of a sweep whose UAV classes fly one after the other.

    ``classes``: per UAV class, (its limits, its airspaces, airspaces per step of one device,
    the ``step_checks`` of one step over its airspaces, its UAV stages' factors). A class's
    airspaces are held ``HELD_COPIES`` times and ``uav_stage_copies`` more while it flies, beside
    its step's temporaries; the next class starts once they are freed, so the largest class
    counts. A class with UAV stages does ``UAV_STAGE_WORK`` of its work. Beside them: the process
    (``SWEEP_RUNTIME_BYTES``) and its ``programs`` (``(loops, kept by an earlier run)`` each:
    ``SWEEP_LOOP_BYTES`` a loop, ``LOADED_LOOP_SHARE`` of it when kept).
    """
    device, seconds = 0.0, 0.0
    for limits, n_airspaces, at_once, work, uav_factors in classes:
        held, s = flying(limits, n_airspaces, 0, work)
        copies = HELD_COPIES + uav_stage_copies(uav_factors)
        temporaries = flying(limits, 0, at_once, 0)[0] - JAX_BASE_BYTES
        device = max(device, copies * (held - JAX_BASE_BYTES) + temporaries)
        seconds += s * (UAV_STAGE_WORK if uav_factors else 1.0)
    code = sum(loops * (LOADED_LOOP_SHARE if kept else 1.0) for loops, kept in programs)
    process = SWEEP_RUNTIME_BYTES + SWEEP_LOOP_BYTES * code
    return device + process, seconds / n_devices


SWEEP_LOOP_COMPILE_S = {"ddpg": 4.0, "straight": 2.0, "apf": 2.5, "mvp": 2.8, "mvp_radar": 3.0,
                        "planner": 5.0}
"""Seconds to trace and compile one loop of a sweep slice (a compaction stage: ``fly`` compiles
its step once per stage) on the reference machine, random airspace, by controller. Measured:
the default sweep's 12 slices of 2 loops (``sweep.json``'s ``programs``, divided by the run's
``slowdown``). A controller not listed costs the largest."""

SWEEP_LOOP_COMPILE_S_PER_MAP_ENTITY = {"mvp": 0.006, "mvp_radar": 0.02, "planner": 0.03}
"""The same, added per entity of a map (obstacle, dynamic obstacle, PPZ): the controllers that
search the map's zones compile them in. Measured on the example city (191 entities)."""

SWEEP_RESET_COMPILE_S = 8.0
"""Seconds to trace and compile one UAV class's reset (reference machine)."""

PROGRAM_LOAD_S = 0.4
"""Seconds to load one program kept by an earlier run (``jaxuam.runtime.program_cache``)."""

FIGURES_PLOT_S = 10.0
"""Seconds to draw a sweep's figures from its table (about fifteen, matplotlib)."""

RECORD_S = 8.0
"""Seconds to compile and fly one recorded episode of a sweep's figures (crossing, five UAVs)
with nothing cached, random airspace; on a map a recorded cell per controller costs its slice's
``sweep_loop_compile_s``."""

RECORD_CACHED_FACTOR = 0.35
"""A recorded episode whose program the compilation cache holds costs this share (tracing is
left): the example city's six went from 158.5 s to 52.7 s."""


def sweep_loop_compile_s(controller: str, map_entities: int) -> float:
    """Seconds to compile one loop of ``controller``'s slice (reference machine)."""
    base = SWEEP_LOOP_COMPILE_S.get(controller, max(SWEEP_LOOP_COMPILE_S.values()))
    return base + SWEEP_LOOP_COMPILE_S_PER_MAP_ENTITY.get(controller, 0.0) * map_entities


def sweep_compile(programs: Sequence[tuple[str | None, int, bool]], map_entities: int) -> float:
    """Seconds to compile or load a sweep's programs: ``(controller, loops, kept)`` each.

    A class's reset has controller ``None`` (and no loop).
    """
    total = 0.0
    for controller, loops, kept in programs:
        if kept:
            total += PROGRAM_LOAD_S
        elif controller is None:
            total += SWEEP_RESET_COMPILE_S
        else:
            total += loops * sweep_loop_compile_s(controller, map_entities)
    return slowdown() * total


def sweep_figures(controllers: Sequence[str], map_entities: int | None, cached: bool) -> float:
    """Seconds to write a sweep's figures: the plots and the recorded episodes.

    ``map_entities``: ``None`` off a map (two recorded episodes), else a recorded cell per
    controller (``controllers``).
    """
    if map_entities is None:
        record = 2 * RECORD_S
    else:
        record = sum(2 * sweep_loop_compile_s(c, map_entities) for c in controllers)
    return slowdown() * (FIGURES_PLOT_S + record * (RECORD_CACHED_FACTOR if cached else 1.0))


def replay_bytes(buffer_size: int, obs_size: int, n_lanes: int, labels: bool = False) -> int:
    """Memory of ``n_lanes`` replay buffers of float32 transitions (with teacher ``labels``), bytes."""
    per_transition = 4 * (2 * obs_size + ACTION_SIZE + 2 + (ACTION_SIZE + 1 if labels else 0))
    return buffer_size * per_transition * n_lanes


def update_macs(ddpg: DDPGConfig, spec: NetSpec) -> float:
    """Multiply-adds of one forward pass of actor and critics for one transition (approximate).

    The set encoder adds its two layers per slot.
    """
    widths = (spec.size, *ddpg.hidden)
    layers = sum(a * b for a, b in zip(widths[:-1], widths[1:], strict=True))
    f = ddpg.encoder_features
    encoder = sum(k * (w * f + f * f) for _, k, w, _ in spec.sets)
    return (1 + ddpg.n_critics) * (layers + encoder) + ddpg.hidden[-1] * (ACTION_SIZE + 1)


TRAINING_PROGRAMS_BYTES = 0.6e9
"""Memory of a training run's compiled programs (its chunk, the in-loop and final evaluations)
and of the compiler, beside the arrays and the evaluation's ``flying`` estimate: ``train.py
--stage free`` peaked at 2.22 GiB against 1.79 GiB estimated without it (issue 44)."""


def training(ddpg: DDPGConfig, spec: NetSpec, steps: int, groups: Sequence[tuple[EnvLimits, int]],
             n_lanes: int, evaluations: Sequence[tuple[float, float]],
             teacher: bool = False) -> tuple[float, float]:
    """(bytes, seconds) of a training run: set-up, compilation, ``steps`` chunks' steps, evaluation.

    ``groups``: (limits, airspaces per lane) of each group; ``evaluations``: the ``evaluation``
    estimate of each stage the run evaluates at its end; ``teacher``: the run carries the
    planner (``TEACHER_STEP_FACTOR``). Memory: the replay buffers, the airspaces, the largest
    evaluation and the programs (``TRAINING_PROGRAMS_BYTES``).
    """
    env_bytes, step_s = 0.0, 0.0
    env_factor = 1.0 + (TEACHER_STEP_FACTOR if teacher else 0.0)
    for limits, n_envs in groups:
        u, k = limits.max_uavs, entity_slots(limits)
        env_bytes += n_lanes * n_envs * u * (k * 48 + 8 * spec.size)
        step_s += n_envs * u * UAV_STEP_S * (1 + k / 10) * env_factor
    eval_bytes = max((b for b, _ in evaluations), default=0.0)
    eval_s = sum(t for _, t in evaluations)
    need = (replay_bytes(ddpg.buffer_size, spec.size, n_lanes, ddpg.clones) + env_bytes
            + eval_bytes + TRAINING_PROGRAMS_BYTES)
    update_s = 10 * ddpg.batch_size * update_macs(ddpg, spec) / UPDATE_FLOP_RATE
    step_s += ddpg.updates_per_step * update_s
    before_s = (SETUP_S_PER_GROUP + CHUNK_COMPILE_S_PER_GROUP) * len(groups)
    return need, slowdown() * (before_s + steps * n_lanes * step_s) + eval_s


LONG_RUN_S = 6 * 3600.0
"""A run estimated to take longer than this (seconds) is refused unless accepted knowingly."""


def format_duration(seconds: float) -> str:
    """``42 s``, ``3.5 min``, ``7.2 h`` or ``3.1 days``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.1f} min"
    if seconds < 2 * 86400:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"


def check_fits(what: str, need_bytes: float, seconds: float, accept_long: bool) -> None:
    """Refuse (``TooLargeError``) a run that cannot fit in memory, or that would run too long.

    ``need_bytes`` and ``seconds`` are estimates from the run's shapes; the message gives them.
    Memory is never waived; a time over ``LONG_RUN_S`` is when ``accept_long``.
    """
    have = available_memory_bytes()
    if need_bytes > MEMORY_SHARE * have:
        raise TooLargeError(
            f"{what} needs about {need_bytes / 2**30:,.1f} GiB of memory but {have / 2**30:.1f} GiB "
            "is available; make it smaller"
        )
    if not math.isfinite(seconds) or (seconds > LONG_RUN_S and not accept_long):
        raise TooLargeError(
            f"{what} would run for about {format_duration(seconds)} on this machine (more than "
            f"{format_duration(LONG_RUN_S)}); make it smaller, or pass --accept-long-run"
        )
