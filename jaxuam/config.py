"""Every constant of the airspace model, once, with the paper reference or the reason for its value.

Pure data: this module imports nothing of the simulator (``jaxuam.layouts`` names the observation
layouts). The stage presets are ``jaxuam.airspace.stages``; the checks that need the simulator's
placement model, ``jaxuam.airspace.validation``.

Two kinds of configuration (``docs/design.md``, "Two config kinds"):

* ``EnvLimits`` is a hashable frozen dataclass. It fixes array shapes (entity maxima, the
  origin grid that depends on the airspace size) and therefore picks the compiled program.
* ``EnvParams`` is a pytree of physics, scenario and reward numbers. Counts of entities live here
  as data, so one compiled ``step`` serves every count up to the maxima, and params can be vmapped.

The paper is Mehditabrizi, Samadzad and Sabzekar, "A deep reinforcement learning approach to
assess the low-altitude airspace capacity for urban air mobility"; references below (Eq., Table,
Method, Results) are to its sections.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass

import numpy as np
from flax import struct

from jaxuam.layouts import ObsLayout, get_layout

G_MPS2 = 9.80665
"""Standard gravity, m/s^2 (the paper states acceleration in units of g)."""

ACTION_SIZE = 2
"""Action width: (ax, ay) in [-1, 1], scaled to +-0.3 g. Paper Eq. 4."""

LOS_SEPARATION_M = 150.0
"""Loss of separation: two UAVs closer than this, metres (about 500 ft, the horizontal size of the
near-mid-air-collision volume of manned aviation; three times the 50 m collision distance)."""

CONFLICT_LOOKAHEAD_S = 30.0
"""Conflict look-ahead, seconds (``jaxuam.evaluation.separation``): two UAVs closing head-on at
2 x 70 m/s cover 4.2 km in it, five braking distances; BlueSky's 300 s is sized for airliners at
5 NM."""

TRAFFIC_VIEWS = ("full", "radar")
"""What the planner's MVP resolves other UAVs against: every UAV, or only what the learned
pilot's radar shows (``control.planner.Planner.traffic``, ``DDPGConfig.teacher_traffic``)."""

REWARD_KINDS = {"dot": 0, "distance": 1, "progress": 2, "route": 3}
"""Destination term of the reward: the dot-product term (Eq. 7), the distance term (Eq. 6), the
progress term (beyond the paper: distance gained per longest step) or the route term (beyond the
paper: a time cost per step here, and the trainer adds the potential of the planner's route,
``jaxuam.training.shaping``; R6 / R7 are not paid)."""

PAPER_REWARDS = ("dot", "distance")
"""The two destination terms the paper compares (its Figure 3, ``train.py --compare-rewards``)."""


MAX_SEED = 2**31 - 1
"""Largest seed: seeds become 32-bit PRNG keys (lanes add their index to the first seed)."""


def check_seed(seed: int, lanes: int = 1) -> None:
    """``ValueError`` for a seed (and ``lanes - 1`` after it) outside ``[0, MAX_SEED]``."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"seed must be an integer, got {seed!r}")
    if not 0 <= seed <= MAX_SEED - (lanes - 1):
        raise ValueError(f"seed must be in [0, {MAX_SEED - (lanes - 1)}], got {seed}")


def _check_shape_int(name: str, value: object, lo: int) -> None:
    """Shape-setting fields must be genuine Python ints (not floats, not bools)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be a Python int >= {lo}, got {value!r}")
    if value < lo:
        raise ValueError(f"{name} must be >= {lo}, got {value!r}")


MAX_ORIGIN_GRID_PER_AXIS = 4096
"""Most origin-grid cells per axis an airspace may have: the grid is held as an array of cell
centres (``scenario.origin_grid``); 10 km at 900 m spacing has 8, 1000 km has 888."""


@dataclass(frozen=True)
class FixedScene:
    """The fixed entities of a map's airspace, metres in its frame (``jaxuam.maps`` builds one).

    Tuples, so that the scene is hashable and can be part of the static ``EnvLimits``: the same
    map compiles one program. Every airspace drawn on it holds these entities in its first slots
    (``jaxuam.airspace.mapped``); its UAVs fly between the vertiports.

    Attributes:
        name: the map's name (for figures and logs).
        vertiports: (x, y) of each vertiport, metres; ``weights`` the demand's share of each
            (summing to 1).
        ppz, ppz_radius_m: PPZ centres (metres) and their safety radii (metres).
        static, static_radius_m: static obstacles (metres) and their safety radii (metres).
        dyn_a, dyn_b, dyn_speed_mps: the ends of each dynamic obstacle's path (metres) and its
            speed along it (m/s).
        sequenced: each vertiport is one pad that sequences its landings and take-offs
            (``jaxuam.airspace.pads``); ``False``: UAVs land on arrival, however many at once.
    """

    name: str
    vertiports: tuple[tuple[float, float], ...]
    weights: tuple[float, ...]
    ppz: tuple[tuple[float, float], ...] = ()
    ppz_radius_m: tuple[float, ...] = ()
    static: tuple[tuple[float, float], ...] = ()
    static_radius_m: tuple[float, ...] = ()
    dyn_a: tuple[tuple[float, float], ...] = ()
    dyn_b: tuple[tuple[float, float], ...] = ()
    dyn_speed_mps: tuple[float, ...] = ()
    sequenced: bool = False

    @property
    def longest_trip_m(self) -> float:
        """The longest distance between two vertiports, metres."""
        v = np.asarray(self.vertiports, np.float64)
        return float(np.max(np.linalg.norm(v[:, None] - v[None], axis=-1)))


@dataclass(frozen=True)
class NeighbourLimits:
    """Static sizes of the neighbour grids (``jaxuam.airspace.neighbours``).

    Cell lists of fixed capacity, through which every pair computation of a large airspace goes.

    Three uniform grids over the airspace, each a square cell at least as wide as the largest
    reach of the computations it serves, so that every pair within reach lies in adjacent cells. Each
    UAV's candidates are three strips of three cells (its row and the rows either side), each strip
    holding at most its ``*_slots`` entities. ``jaxuam.evaluation.neighbourhood`` picks and sizes
    them from N, the area and the model's numbers.

    Attributes:
        near_m: cell side of the near grid, metres: sensing (radar and nearest obstacle),
            collisions and APF.
        far_m: cell side of the far grid, metres: MVP's look-ahead (MVP and the planner's
            tactical layer).
        conflict_m: cell side of the separation log's grid of UAVs only, metres: its conflict
            look-ahead.
        near_slots, far_slots: the most entities (static and dynamic obstacles and flying UAVs)
            one strip of three cells may hold; more is an overflow, reported, never silent.
        conflict_slots: the most flying UAVs one strip of the separation log's grid may hold.
        los_slots: the most UAVs after it (in slot order) one UAV may be in loss of separation
            with at once in the separation log; more is an overflow too.
    """

    near_m: float
    far_m: float
    conflict_m: float
    near_slots: int
    far_slots: int
    conflict_slots: int
    los_slots: int

    def __post_init__(self) -> None:
        for name in ("near_slots", "far_slots", "conflict_slots", "los_slots"):
            _check_shape_int(name, getattr(self, name), 1)
        for name in ("near_m", "far_m", "conflict_m"):
            value = getattr(self, name)
            if not (isinstance(value, numbers.Real) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")

    def scaled(self, factor: int) -> NeighbourLimits:
        """These grids with ``factor`` times the slots (the redo after an overflow)."""
        return dataclasses.replace(self, near_slots=self.near_slots * factor,
                                   far_slots=self.far_slots * factor,
                                   conflict_slots=self.conflict_slots * factor,
                                   los_slots=self.los_slots * factor)


@dataclass(frozen=True)
class EnvLimits:
    """Static limits: everything that fixes array shapes and so selects the compiled program.

    Attributes:
        max_uavs: UAV slots per airspace.
        max_static: static-obstacle slots per airspace.
        max_dynamic: dynamic-obstacle slots per airspace.
        max_ppz: prior-permission-zone slots per airspace.
        area_m: side of the square airspace, metres (paper, Results scenario 2: 10 km x 10 km);
            a map's airspace: its extent east.
        height_m: a map's airspace: its extent north, metres (``None``: square, ``area_m``).
        origin_spacing_m: minimum distance between two UAV origins, metres (paper: 900 m).
        edge_margin_m: origins and destinations are at least this far inside the border, metres;
            chosen so that a UAV does not leave the airspace on its first steps.
        origin_cell_factor: origin-grid cell side over ``origin_spacing_m``; the jitter inside a
            cell is (cell - spacing) / 2 per axis, so any two origins are >= spacing apart. 1.25
            keeps a visible random jitter (+-112 m) and still fits 64 origins in 10 km x 10 km.
        destination_candidates: uniform draws per destination; the first one at least
            ``min_trip_m`` from the origin is taken (no rejection loop; a farthest-corner
            fallback covers the case where none qualifies).
        spacing_candidates: further uniform draws per destination, for when none of the first
            ``destination_candidates`` is spaced from the other endpoints.
        placement_candidates: candidate placements per obstacle or PPZ along its owner's trip;
            the first one clear of every origin and destination is taken.
        uniform_candidates: uniform candidate placements per obstacle or PPZ, the fallback when
            no along-trip one is clear (the only ones with ``uniform_placement``); without a
            clear one the entity is left out (inactive).
        obs_layout: name of the observation layout (``jaxuam.layouts.OBS_LAYOUTS``):
            ``"paper"``, the paper's 8 values (Eq. 3); ``"radar"``, the K nearest obstacles, UAVs
            and PPZs with relative velocities in the UAV's frame (``jaxuam.airspace.radar``).
        scene: a map's fixed entities (``FixedScene``), or ``None`` for an airspace drawn at
            random; its entities take the first slots of ``max_static``, ``max_dynamic`` and
            ``max_ppz`` (the rest are drawn as ``Scenario`` asks).
        neighbours: the neighbour grids (``NeighbourLimits``) every pair computation goes
            through, or ``None`` for dense pairs (every UAV against every entity: faster for
            small N).
    """

    max_uavs: int = 1
    max_static: int = 0
    max_dynamic: int = 0
    max_ppz: int = 0
    area_m: float = 10_000.0
    origin_spacing_m: float = 900.0
    edge_margin_m: float = 500.0
    origin_cell_factor: float = 1.25
    destination_candidates: int = 16
    spacing_candidates: int = 48
    placement_candidates: int = 8
    uniform_candidates: int = 128
    obs_layout: str = "paper"
    height_m: float | None = None
    scene: FixedScene | None = None
    neighbours: NeighbourLimits | None = None

    def __post_init__(self) -> None:
        for name in ("max_uavs", "destination_candidates", "spacing_candidates",
                     "placement_candidates", "uniform_candidates"):
            _check_shape_int(name, getattr(self, name), 1)
        for name in ("max_static", "max_dynamic", "max_ppz"):
            _check_shape_int(name, getattr(self, name), 0)
        for name in ("area_m", "origin_spacing_m", "edge_margin_m", "origin_cell_factor"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(
                    value):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        for name in ("area_m", "origin_spacing_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0 <= self.edge_margin_m < self.area_m / 2:
            raise ValueError(
                f"edge_margin_m must be in [0, area_m / 2) = [0, {self.area_m / 2}), "
                f"got {self.edge_margin_m}"
            )
        if not self.origin_cell_factor >= 1.0:
            raise ValueError(f"origin_cell_factor must be >= 1, got {self.origin_cell_factor}")
        cells = self.usable_m / (self.origin_spacing_m * self.origin_cell_factor)
        if not cells <= MAX_ORIGIN_GRID_PER_AXIS:
            raise ValueError(
                f"the origin grid would have {cells:.3g} cells per axis (usable_m / "
                f"(origin_spacing_m * origin_cell_factor)), more than {MAX_ORIGIN_GRID_PER_AXIS}; "
                "use a smaller area_m or a larger origin_spacing_m"
            )
        get_layout(self.obs_layout)  # ValueError for a name no module registered
        self._check_scene()

    def _check_scene(self) -> None:
        """``ValueError`` for a rectangle without a map, or a map that does not fit the slots."""
        if self.height_m is not None and self.scene is None:
            raise ValueError("a rectangular airspace (height_m) is a map's: give its scene")
        if self.height_m is not None and not (isinstance(self.height_m, numbers.Real)
                                              and math.isfinite(self.height_m)
                                              and self.height_m > 2 * self.edge_margin_m):
            raise ValueError(f"height_m must be a finite number > 2 edge_margin_m, got "
                             f"{self.height_m!r}")
        if self.scene is None:
            return
        for name, have in (("max_static", len(self.scene.static)),
                           ("max_dynamic", len(self.scene.dyn_a)), ("max_ppz", len(self.scene.ppz))):
            if getattr(self, name) < have:
                raise ValueError(f"{name} = {getattr(self, name)} holds fewer slots than the "
                                 f"map's {have}")

    @property
    def extent_m(self) -> tuple[float, float]:
        """(east, north) extent of the airspace, metres."""
        return self.area_m, self.area_m if self.height_m is None else self.height_m

    @property
    def layout(self) -> ObsLayout:
        """The ``ObsLayout`` that ``obs_layout`` names (``jaxuam.layouts``)."""
        return get_layout(self.obs_layout)

    @property
    def obs_size(self) -> int:
        """Observation values per UAV in this layout."""
        return self.layout.size

    @property
    def usable_m(self) -> float:
        """Side of the square in which origins and destinations are drawn, metres."""
        return self.area_m - 2.0 * self.edge_margin_m

    @property
    def origin_grid_per_axis(self) -> int:
        """Origin-grid cells per axis (0 when not even one cell fits)."""
        return int(math.floor(self.usable_m / (self.origin_spacing_m * self.origin_cell_factor)))

    @property
    def origin_slots(self) -> int:
        """How many UAV origins fit ``origin_spacing_m`` apart on the origin grid.

        A single UAV needs no spacing and always fits.
        """
        return max(self.origin_grid_per_axis**2, 1)


def limits_fields(limits: EnvLimits) -> dict:
    """``limits``' fields by name, shallow (``dataclasses.asdict`` would turn a scene into a dict)."""
    return {f.name: getattr(limits, f.name) for f in dataclasses.fields(limits)}


@struct.dataclass
class Physics:
    """Kinematics, event distances and time (paper, Method and Table 1)."""

    dt_s: float = 1.0  # Table 1: agent time step 1 s.
    max_steps: int = 800  # Table 1: maximum steps of one episode (a truncation).
    max_accel_mps2: float = 0.3 * G_MPS2  # Method and Eq. 4: +-0.3 g per axis.
    max_speed_mps: float = 70.0  # Method: maximum velocity 70 m/s (norm clipped).
    arrival_radius_m: float = 100.0  # Method: arrived within 100 m of the destination.
    obstacle_safety_m: float = 50.0  # Method: safety distance from obstacles (and other UAVs).
    ppz_safety_m: float = 1000.0  # Method: safety distance from a PPZ.
    dyn_speed_min_mps: float = 20.0  # Method: dynamic obstacles move at 20-50 m/s.
    dyn_speed_max_mps: float = 50.0
    # Open in the paper: half-length of a dynamic obstacle's back-and-forth path. 500 m gives a
    # 1 km sweep across the UAV's line: wide enough that timing matters, short enough that the
    # obstacle stays near the line it guards.
    dyn_half_path_m: float = 500.0


@struct.dataclass
class Scenario:
    """Entity counts and where entities are placed (paper: Method, Training, Results).

    Obstacles and PPZs are placed along their owner UAV's origin->destination line (owner of entity
    ``k`` is UAV ``k mod n_uavs``) at a random fraction ``t`` of the trip and a random lateral
    offset, so that they stand in the way of a straight flight (or, with ``uniform_placement``,
    uniformly over the airspace): a straight-line controller must fail often in ``ppz`` and
    ``dense`` (``docs/design.md``, "Stages"). ``docs/model.md`` reports how often it fails.
    """

    n_uavs: int = 1
    n_static: int = 0
    n_dynamic: int = 0
    n_ppz: int = 0
    # Open in the paper: minimum origin->destination distance. 4 km is a real trip (57 s at
    # full speed) and leaves room for a PPZ (1 km safety distance) between the two ends.
    min_trip_m: float = 4000.0
    # Extra clearance between an origin or destination and any safety zone, metres, so that a
    # UAV neither starts in a zone nor must enter one to arrive (arrival radius is 100 m).
    endpoint_clearance_m: float = 200.0
    # Least distance between any two endpoints (an origin or destination) of different UAVs,
    # metres: vertiports are real places. 300 m = two loss-of-separation distances, so two UAVs
    # hovering at neighbouring pads are not in a loss of separation.
    endpoint_spacing_m: float = 300.0
    static_t_lo: float = 0.1
    static_t_hi: float = 0.9
    static_lateral_m: float = 150.0  # a point obstacle with 50 m safety blocks 1/3 of the time
    dyn_t_lo: float = 0.25
    dyn_t_hi: float = 0.75
    ppz_t_lo: float = 0.3  # 0.3 x 4 km = 1.2 km = PPZ safety (1 km) + endpoint clearance
    ppz_t_hi: float = 0.7
    ppz_lateral_m: float = 2000.0  # a 1 km-safety PPZ blocks the straight line half the time
    # 0: obstacles and PPZs along their owner's trip (above); 1: uniformly over the usable square
    # (the capacity sweep: a density that does not depend on how many UAVs share it).
    uniform_placement: int = 0


@struct.dataclass
class Sensing:
    """How the observation is normalised (``docs/design.md``, "Observation layouts")."""

    # Open in the paper (its conclusion mentions radar range as future work): an obstacle or UAV
    # is seen when its safety zone is within 1000 m; braking from 70 m/s at 0.3 g takes 833 m.
    obstacle_range_m: float = 1000.0
    # A PPZ is seen when its 1 km safety boundary is within 2000 m: a PPZ must be rounded wide.
    ppz_range_m: float = 2000.0
    # d_f is divided by this: the paper's 10 km airspace (``make_stage`` sets the airspace's side)
    position_scale_m: float = 10_000.0
    # The radar layout (the paper's "more powerful radar"): obstacles and UAVs are seen when their
    # safety zone is within 2000 m, 14 s ahead for two UAVs closing head-on at 2 x 70 m/s.
    radar_range_m: float = 2000.0


@struct.dataclass
class RewardParams:
    """Reward constants of Eq. 5-8. The paper names the terms but not their values.

    Arrival and exit (R1, R2) are 20 step-rewards large: with gamma 0.9-0.95 the shaping terms sum to
    at most ~10-20 over the effective horizon. Collision and PPZ entry (R3, R4) are -50: a PPZ is
    seen ~30 steps before entry, where gamma^30 ~ 0.2 leaves -10, more than the ~8 that a detour
    around it costs in the dot term; at -20 flying straight into the PPZ was the better deal for a
    myopic critic (measured: training plateaued with PPZ entry the main failure).
    """

    # 0: dot-product term (Eq. 7); 1: distance term (Eq. 6); 2: progress term (beyond the paper)
    kind: int = REWARD_KINDS["dot"]
    r_arrive: float = 20.0  # R1, Eq. 5 and 8
    r_exit: float = -20.0  # R2
    r_collide: float = -50.0  # R3, Eq. 8
    r_ppz: float = -50.0  # R4, Eq. 8
    # Eq. 7: alpha * dot - beta if dot > threshold else gamma * dot - beta. With alpha = 1,
    # gamma = 0.5, beta = 0.1 a well-aimed step earns 0.8-0.9, any worse one at most 0.35, and
    # hovering (no displacement, dot = 0) costs -0.1 per step.
    dot_alpha: float = 1.0
    dot_gamma: float = 0.5
    dot_beta: float = 0.1
    dot_threshold: float = 0.9  # Eq. 7: "close to the shortest path"
    # Eq. 6: beta * exp(-alpha * D_F) - beta; with alpha = 1 / 2 km the term is -0.86 at 4 km, -0.39
    # at 1 km and 0 at the destination.
    dist_alpha_per_m: float = 1.0 / 2000.0
    dist_beta: float = 1.0
    # Progress term: distance gained toward the destination per longest step, minus 0.1 per step.
    # Eq. 7 pays 0.8-0.9 for a well-aimed step at any speed, so its pilots fly at 14-40 m/s of the
    # 70 allowed and a detour costs more the slower they fly (``docs/design.md``, "The progress
    # reward is a switch").
    progress_beta: float = 0.1
    # Route term: the environment charges the time cost per flying step; the trainer adds
    # ``route_weight * (Phi(s') - Phi(s))`` with ``Phi = -(metres to go along the planner's
    # route) / (longest step)``, so a step at full speed along the route earns ``route_weight``
    # and hovering earns nothing (``jaxuam.training.shaping``). ``route_exact`` = 1 adds it as
    # ``gamma Phi(s') - Phi(s)`` instead (Ng et al.'s policy-invariant form): it leaves arriving
    # worth only about ``gamma^T R1`` more than hovering, and measured, training fell apart.
    route_weight: float = 1.0
    route_time_cost: float = 0.1
    route_exact: int = 0
    # Eq. 8 R6 / R7: -w * closeness * max(e_toward . e_displacement, 0): penalised for moving
    # toward the nearest obstacle / PPZ, in proportion to how close it is (closeness in [0, 1]).
    # Moving away scores 0, higher than moving toward, as the paper asks ("increases when the UAV
    # moves away"); a positive reward for moving away was farmed by the agent (hovering back and
    # forth near a PPZ until the time-out), so it is not paid.
    w_obstacle: float = 1.0
    w_ppz: float = 1.0


@struct.dataclass
class EnvParams:
    """Every traced number of the model: a pytree that ``jax.vmap`` can batch."""

    physics: Physics = Physics()
    scenario: Scenario = Scenario()
    sensing: Sensing = Sensing()
    reward: RewardParams = RewardParams()


def as_float32(params: EnvParams) -> EnvParams:
    """Params with every leaf a numpy array whose dtype follows its field: int32 or float32.

    The dtype comes from the field's declared type, not from the Python value, so ``n_static=2.0``
    becomes int32 and ``ppz_lateral_m=1500`` float32, and all params share one jit signature.
    Numpy, not jax, arrays: building and checking a configuration starts no JAX backend, so a
    command checks its input before it joins other processes (``jax.distributed``).
    """

    def cast(obj):
        changes = {}
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if dataclasses.is_dataclass(value):
                changes[f.name] = cast(value)
            else:
                dtype = np.int32 if f.type in ("int", int) else np.float32
                changes[f.name] = np.asarray(value).astype(dtype)
        return obj.replace(**changes)

    return cast(params)
