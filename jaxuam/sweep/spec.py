"""What a capacity sweep runs: its cells, their command-line syntax, and the checks before compiling.

A cell is (controller, obstacle density, N UAVs per airspace); each runs ``episodes`` airspaces.
On a map (``SweepSpec.scene``) every airspace holds the map's zones and obstacles, its UAVs fly
between its vertiports, and a density is what is drawn at random on top of the map.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

from jaxuam.airspace.stages import get_stage, make_stage
from jaxuam.airspace.validation import validate
from jaxuam.config import EnvLimits, EnvParams, FixedScene, Physics, Scenario, check_seed, limits_fields
from jaxuam.control import REGISTRY, controller_names
from jaxuam.control.planner import setup_bytes
from jaxuam.evaluation.compaction import sweep_factors, sweep_uav_factors
from jaxuam.evaluation.neighbourhood import pick_neighbours
from jaxuam.evaluation.rollout import INIT_BATCH
from jaxuam.runtime import sizing

DEFAULT_NS = "1..20"
DEFAULT_STATIC = "0,15,30"
DEFAULT_DYNAMIC = "0,2,4"
DEFAULT_PPZ = "0"
DEFAULT_AREA = "10x10"
"""The default sweep: N = 1..20 and three densities of scenario 2 (no PPZs): none, 15 static and
2 dynamic obstacles, 30 and 4 (placed uniformly, 15 static obstacles block about 10% of
straight trips)."""

PLACEMENTS = ("uniform", "trip")
"""Where a sweep's obstacles and PPZs go (``SweepSpec.placement``)."""

MAX_ZONE_SHARE = 0.5
"""A density whose safety zones would cover more than this share of the usable airspace is
refused: origins and destinations could not be kept clear of them (placement would drop many)."""

DEFAULT_FLIGHTS = 1000
"""UAV flights per cell when neither ``--flights`` nor ``--episodes`` is given: every cell holds
the same evidence, ``ceil(1000 / N)`` airspaces of N UAVs (1,000 lone flights at N = 1, 50
airspaces at N = 20), so the capacity is not decided by the cell with the fewest flights.
1,000 flights that all arrive give a lower bound of 0.996."""

MIN_EPISODES = 20
"""Fewest airspaces a cell sized by flights flies (``SweepSpec.min_episodes``): the intervals
come from the variation between airspaces (``evaluation.intervals``), and a normal interval from
a handful of them is too narrow (a Student t with 4 degrees of freedom is 1.42 times the normal's
width; with 19, 1.07). It decides from N = 51 on at 1,000 flights."""

DEFAULT_THRESHOLDS = (0.8, 0.95)
"""Capacity thresholds of the fitted UAV success curve (the paper's level, and a strict one)."""


UAV_CLASS_FACTOR = 2
"""The sweep flies its cells in UAV classes: airspaces of N UAVs are padded to the smallest of
``M, M / 2, M / 4, ...`` (``M`` the sweep's largest N, halved down to ``MIN_CLASS_UAVS``; and
``LONE_CLASS_UAVS`` in a sweep sized by flights) that holds N, not all to ``M``: a step costs
about U (U + obstacles) per airspace of U slots."""

MIN_CLASS_UAVS = 16
"""The smallest UAV class. Each class compiles its own copy of every controller's step (and
reset): on the default sweep (N = 1..20) classes of 10 and 20 UAVs ran 34 s faster but compiled
29 s longer than one class of 20, so it keeps one; N = 1..64 flies in classes of 16, 32, 64."""


LONE_CLASS_UAVS = 4
"""A sweep sized by flights (``SweepSpec.flights``) flies its cells of at most this many UAVs in a
class of their own, below ``MIN_CLASS_UAVS``: there they hold most airspaces (N = 1..4 are 58% of
the default sweep's at 1,000 flights per cell), and in a class of 20 slots an airspace of one UAV
pays for 20. Measured on the default sweep (this 2-core machine): run 258.1 -> 167.4 s, for one
more class to compile."""


MAX_LIST_VALUES = 10_000
"""Longest list ``parse_int_list`` accepts (a range is sized before it is expanded)."""


def parse_int_list(spec: str, name: str, lo: int, keep_order: bool = False) -> tuple[int, ...]:
    """Parse ``a..b``, ``a..b:step`` and comma lists of those (``1,2,5..10``) into ints.

    The result is sorted without repeats, or with ``keep_order`` in the order written (density
    lists pair up by position). Raises ``ValueError`` (naming ``name``) for empty, non-integer,
    reversed (``20..1``) or below-``lo`` specifications, and for a step below 1.
    """
    if spec is None or not str(spec).strip():
        raise ValueError(f"{name} is empty; give e.g. 1..20, 1..20:2 or 1,2,5..10")
    values: list[int] = []
    for part in str(spec).split(","):
        part = part.strip()
        m = re.fullmatch(r"(-?\d+)\.\.(-?\d+)(?::(-?\d+))?", part)
        if m:
            a, b = int(m.group(1)), int(m.group(2))
            step = int(m.group(3)) if m.group(3) is not None else 1
            if b < a:
                raise ValueError(f"{name}: range {part!r} runs backwards; write {b}..{a}")
            if step < 1:
                raise ValueError(f"{name}: step in {part!r} must be >= 1")
            chunk = range(a, b + 1, step)
            if len(chunk) > MAX_LIST_VALUES:
                raise ValueError(f"{name}: {part!r} has {len(chunk):,} values; at most "
                                 f"{MAX_LIST_VALUES:,} are accepted")
        elif re.fullmatch(r"-?\d+", part):
            chunk = [int(part)]
        else:
            raise ValueError(f"{name}: cannot read {part!r}; give e.g. 1..20, 1..20:2 or 1,2,5..10")
        for v in chunk:
            if v < lo:
                raise ValueError(f"{name}: {v} is below the smallest allowed value {lo}")
            values.append(v)
    return tuple(values) if keep_order else tuple(sorted(set(values)))


def parse_area_km(spec: str) -> float:
    """Parse ``--area`` (``10x10``, kilometres) into the side of the square airspace in metres."""
    m = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*[xX]\s*(\d+(?:\.\d+)?)\s*", str(spec))
    if not m:
        raise ValueError(f"--area: cannot read {spec!r}; give WIDTHxHEIGHT in km, e.g. 10x10")
    w, h = float(m.group(1)), float(m.group(2))
    if w != h:
        raise ValueError(f"--area: only square airspaces are modelled, got {w:g} x {h:g} km")
    if not 2.0 <= w <= 1000.0:
        raise ValueError(f"--area: side must be in [2, 1000] km, got {w:g}")
    return w * 1000.0


FREE_PADS, SEQUENCED_PADS = "free", "sequenced"
VERTIPORT_MODES = (FREE_PADS, SEQUENCED_PADS)
"""How a map's vertiports work (``--vertiports``): UAVs land however many at once, or each is one
pad that sequences its landings and take-offs (``jaxuam.airspace.pads``)."""


def airspace_fields(on_map, map_path: str | None, area: str | None,
                    vertiports: str = FREE_PADS) -> dict:
    """``SweepSpec``'s airspace fields: a map's extent and scene, or a square of ``--area`` km.

    ``on_map``: the ``jaxuam.maps.AirspaceMap`` read from ``map_path``, or ``None``;
    ``vertiports``: one of ``VERTIPORT_MODES``, the map's. ``ValueError`` for an ``--area`` that
    cannot be read, or sequenced vertiports without a map.
    """
    if vertiports not in VERTIPORT_MODES:
        raise ValueError(f"--vertiports must be one of {', '.join(VERTIPORT_MODES)}, got "
                         f"{vertiports!r}")
    if on_map is not None:
        scene = on_map.scene()
        if vertiports == SEQUENCED_PADS:
            scene = dataclasses.replace(scene, sequenced=True)
        return {"area_m": on_map.width_m, "height_m": on_map.height_m, "scene": scene,
                "map_path": map_path, "map_sha256": on_map.sha256,
                "map_projection_error_m": on_map.projection_error_m}
    if vertiports == SEQUENCED_PADS:
        raise ValueError("--vertiports sequenced needs a map (--map): a random airspace has no "
                         "vertiports")
    return {"area_m": parse_area_km(area or DEFAULT_AREA)}


def vertiports_of(spec: SweepSpec) -> str | None:
    """The ``VERTIPORT_MODES`` entry of ``spec``'s map, ``None`` without one (``sweep.json``)."""
    if spec.scene is None:
        return None
    return SEQUENCED_PADS if spec.scene.sequenced else FREE_PADS


@dataclass(frozen=True)
class Density:
    """Obstacle counts per airspace: static obstacles, dynamic obstacles, PPZs."""

    static: int
    dynamic: int
    ppz: int

    @property
    def label(self) -> str:
        """Short name, e.g. ``9s1d0p``."""
        return f"{self.static}s{self.dynamic}d{self.ppz}p"

    def plus(self, fixed: tuple[int, int, int]) -> Density:
        """These counts with a map's own ``fixed`` (static, dynamic, PPZs) added."""
        s, d, p = fixed
        return Density(self.static + s, self.dynamic + d, self.ppz + p)


def zip_densities(static: tuple[int, ...], dynamic: tuple[int, ...],
                  ppz: tuple[int, ...]) -> tuple[Density, ...]:
    """Pair the ``--static``, ``--dynamic`` and ``--ppz`` lists into densities, in list order.

    A list of one value is repeated; otherwise the lists must have equal lengths.
    """
    n = max(len(static), len(dynamic), len(ppz))
    out = []
    for name, lst in (("--static", static), ("--dynamic", dynamic), ("--ppz", ppz)):
        if len(lst) not in (1, n):
            raise ValueError(
                f"{name} has {len(lst)} values but another density list has {n}; give lists of "
                "equal length (one value is repeated)"
            )
    for i in range(n):
        s, d, p = (lst[0] if len(lst) == 1 else lst[i] for lst in (static, dynamic, ppz))
        out.append(Density(s, d, p))
    return tuple(out)


@dataclass(frozen=True)
class SweepSpec:
    """What a sweep runs.

    Attributes:
        ns: UAV counts per airspace.
        densities: obstacle densities.
        controllers: registered controller names (``jaxuam.control.controller_names()``); a
            controller that flies a trained policy may name its run folder, ``ddpg=RUN``, so
            that several policies (of any observation layouts) compare on the same episodes.
        episodes: airspaces per cell, when ``flights`` is ``None``.
        flights: UAV flights per cell: a cell of N UAVs flies ``ceil(flights / N)`` airspaces,
            and at least ``min_episodes`` (``episodes_of``); ``None``: ``episodes`` airspaces in
            every cell.
        min_episodes: the fewest airspaces of a cell sized by ``flights``.
        area_m: side of the square airspace, metres.
        seed: PRNG seed of the episodes.
        placement: ``"uniform"`` (obstacles and PPZs anywhere in the airspace: a density that
            does not depend on N) or ``"trip"`` (along the UAVs' trips, as in training: with
            few UAVs all obstacles crowd onto their few trips).
        scene: a map's fixed entities (``jaxuam.maps``), or ``None``; ``area_m`` and
            ``height_m`` are then the map's extent east and north, metres.
        map_path: the map file, as given (for the record); ``map_sha256`` the SHA-256 of its
            bytes as read, ``map_projection_error_m`` the largest distance error of its
            projection, metres (``jaxuam.maps.AirspaceMap.projection_error_m``).
        grid_scale: the neighbour grids' slots are this many times their size
            (``jaxuam.evaluation.neighbourhood``; doubled by the sweep after an overflow).
    """

    ns: tuple[int, ...]
    densities: tuple[Density, ...]
    controllers: tuple[str, ...]
    episodes: int = 100
    flights: int | None = None
    min_episodes: int = MIN_EPISODES
    area_m: float = 10_000.0
    seed: int = 0
    placement: str = "uniform"
    scene: FixedScene | None = None
    height_m: float | None = None
    map_path: str | None = None
    map_sha256: str | None = None
    map_projection_error_m: float | None = None
    grid_scale: int = 1

    def episodes_of(self, n: int) -> int:
        """Airspaces (episodes) of a cell of ``n`` UAVs (``flights`` or ``episodes``)."""
        if self.flights is None:
            return self.episodes
        return max(-(-self.flights // n), self.min_episodes)

    @property
    def airspaces(self) -> int:
        """Airspaces of the whole sweep, every controller's."""
        return sum(self.episodes_of(n) for _, _, n in self.cells())

    @property
    def uav_flights(self) -> int:
        """UAV flights of the whole sweep, every controller's."""
        return sum(n * self.episodes_of(n) for _, _, n in self.cells())

    @property
    def fixed_counts(self) -> tuple[int, int, int]:
        """The map's (static obstacles, dynamic obstacles, PPZs); zeros without a map."""
        sc = self.scene
        return (0, 0, 0) if sc is None else (len(sc.static), len(sc.dyn_a), len(sc.ppz))

    def label(self, density: Density) -> str:
        """``density``'s name as the airspace holds it: on a map, its own entities included.

        ``45s2d2p`` for a map of 45 static, 2 dynamic obstacles and 2 PPZs with nothing drawn on
        top; without a map ``density.label``.
        """
        return density.plus(self.fixed_counts).label

    @property
    def area_m2(self) -> float:
        """The airspace's area, square metres."""
        return self.area_m * (self.area_m if self.height_m is None else self.height_m)

    @property
    def limits(self) -> EnvLimits:
        """The static shape maxima of the sweep (a map's entities included)."""
        n_static, n_dynamic, n_ppz = self.fixed_counts
        return EnvLimits(
            max_uavs=max(self.ns),
            max_static=n_static + max(d.static for d in self.densities),
            max_dynamic=n_dynamic + max(d.dynamic for d in self.densities),
            max_ppz=n_ppz + max(d.ppz for d in self.densities),
            area_m=self.area_m,
            height_m=self.height_m,
            scene=self.scene,
        )

    @property
    def uav_classes(self) -> tuple[int, ...]:
        """The UAV slot counts the cells are flown in, ascending (``UAV_CLASS_FACTOR``)."""
        return tuple(sorted({self.uav_class(n) for n in self.ns}))

    def uav_class(self, n: int) -> int:
        """The UAV slots an airspace of ``n`` UAVs is flown in (the smallest class holding it)."""
        ladder, size = [], max(self.ns)
        while True:
            ladder.append(size)
            smaller = math.ceil(size / UAV_CLASS_FACTOR)
            if smaller < MIN_CLASS_UAVS or smaller == size:
                break
            size = smaller
        if self.flights is not None and min(self.ns) <= LONE_CLASS_UAVS < ladder[-1]:
            ladder.append(LONE_CLASS_UAVS)
        return min(c for c in ladder if c >= n)

    def class_limits(self, n_uavs: int) -> EnvLimits:
        """The sweep's limits with ``n_uavs`` UAV slots (one UAV class).

        Dense pairs or neighbour grids, as ``neighbourhood.pick_neighbours`` chooses.
        """
        limits = dataclasses.replace(self.limits, max_uavs=n_uavs)
        return pick_neighbours(limits, base_params(self), self.grid_scale)

    def cells(self) -> list[tuple[str, Density, int]]:
        """Every (controller, density, N) cell, controller-major."""
        return [(c, d, n) for c in self.controllers for d in self.densities for n in self.ns]


def base_params(spec: SweepSpec) -> EnvParams:
    """The scenario-2 (``swarm``) params with the sweep's maxima as counts (for validation).

    On a map the counts are those drawn on top of it (its own entities are always there), and
    an episode lasts as the map's trips need (``airspace.mapped.map_max_steps``).
    """
    lim = spec.limits
    _, params = make_stage(
        "swarm",
        limits_overrides=limits_fields(lim),
        scenario_overrides={"n_uavs": lim.max_uavs,
                            "n_static": max(d.static for d in spec.densities),
                            "n_dynamic": max(d.dynamic for d in spec.densities),
                            "n_ppz": max(d.ppz for d in spec.densities),
                            "uniform_placement": int(spec.placement == "uniform")},
    )
    return params


def split_controller(label: str) -> tuple[str, str | None]:
    """``"ddpg=runs/x"`` -> ``("ddpg", "runs/x")``; ``"mvp"`` -> ``("mvp", None)``."""
    name, _, run = label.partition("=")
    return name.strip(), (run.strip() or None) if run else None


def check_spec(spec: SweepSpec) -> None:
    """Raise ``ValueError`` for a sweep that cannot run, before anything compiles."""
    known = controller_names()
    unknown = [c for c in spec.controllers if split_controller(c)[0] not in known]
    if unknown or not spec.controllers:
        raise ValueError(f"unknown controller(s) {unknown}; choose from {', '.join(known)}")
    for label in spec.controllers:
        name, run = split_controller(label)
        if run is not None and not REGISTRY[name].needs_policy:
            raise ValueError(f"controller {name!r} flies no trained policy: {label!r} cannot name one")
    if len(set(spec.densities)) != len(spec.densities):
        raise ValueError(f"a density is listed twice: {', '.join(d.label for d in spec.densities)}")
    if len(set(spec.controllers)) != len(spec.controllers):
        raise ValueError(f"controllers listed twice: {', '.join(spec.controllers)}")
    if spec.placement not in PLACEMENTS:
        raise ValueError(f"unknown placement {spec.placement!r}; choose from {', '.join(PLACEMENTS)}")
    if spec.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {spec.episodes}")
    if spec.flights is not None and spec.flights < 1:
        raise ValueError(f"--flights must be >= 1, got {spec.flights}")
    check_seed(spec.seed)
    _check_zone_share(spec)  # before base_params validates: its placement check measures resets
    validate(spec.limits, base_params(spec))


def _check_zone_share(spec: SweepSpec) -> None:
    """``ValueError`` for a density whose safety zones would cover too much (``MAX_ZONE_SHARE``).

    With the zones of ``base_params``'s stage, before it is built (and validated).
    """
    ph, sc = Physics(), Scenario(**dict(get_stage("swarm").scenario))
    w, h = spec.limits.extent_m
    m = spec.limits.edge_margin_m
    usable_m2 = (w - 2 * m) * (h - 2 * m)
    if not usable_m2 > 0:  # no usable airspace: validate says why
        return
    for d in spec.densities:
        zones_m2 = math.pi * (
            (d.static + d.dynamic) * (float(ph.obstacle_safety_m) + float(sc.endpoint_clearance_m)) ** 2
            + d.ppz * (float(ph.ppz_safety_m) + float(sc.endpoint_clearance_m)) ** 2
        )
        if zones_m2 > MAX_ZONE_SHARE * usable_m2:
            raise ValueError(
                f"density {d.label} cannot be placed: its safety zones (plus the "
                f"{float(sc.endpoint_clearance_m):g} m endpoint clearance) would cover "
                f"{zones_m2 / usable_m2:.0%} of the usable airspace, more than "
                f"{MAX_ZONE_SHARE:.0%}; use fewer obstacles or PPZs, or a larger --area"
            )


def estimate(spec: SweepSpec, n_devices: int, kept: Sequence[bool] | None = None,
             ) -> tuple[float, float]:
    """(bytes of memory, seconds of flying) the sweep will take (``jaxuam.runtime.sizing.sweep``).

    Per UAV class: a padded UAV slot costs as much as a flying UAV; the class's airspaces are
    shared among the controllers' slices, which fly one after the other on every device.
    ``kept``: per program, whether an earlier run kept it (``jaxuam.sweep.run.program_plan``;
    ``None``: every program compiles). With the planner, its route set-up of ``INIT_BATCH``
    airspaces at a time on every device (``planner.setup_bytes``) is added, the largest class's.
    """
    classes, setup = [], 0.0
    fixed = sum(spec.fixed_counts)
    for u in spec.uav_classes:
        cells = [(d, n) for _, d, n in spec.cells() if spec.uav_class(n) == u]
        n_airspaces = sum(spec.episodes_of(n) for _, n in cells)
        at_once = n_airspaces / max(len(spec.controllers), 1) / n_devices
        limits = spec.class_limits(u)
        work = sum(spec.episodes_of(n) * sizing.step_checks(u, sizing.checked_entities(
            limits, u + fixed + d.static + d.dynamic + d.ppz)) for d, n in cells)
        classes.append((limits, n_airspaces, at_once, work, sweep_uav_factors(limits)))
        setup = max(setup, min(at_once, INIT_BATCH) * n_devices
                    * setup_bytes(limits, u))
    loops = [1 + len(sweep_factors(limits)) + len(uav_factors)
             for limits, *_, uav_factors in classes]  # one per stage of a flight
    shape = [lp for n in loops for lp in (1, *[n] * len(spec.controllers))]  # a reset, flights
    kept = [False] * len(shape) if kept is None else list(kept)
    programs = list(zip(shape, kept, strict=True))
    need, seconds = sizing.sweep(classes, n_devices, programs)
    if "planner" in {split_controller(c)[0] for c in spec.controllers}:
        need += setup
    return need, seconds
