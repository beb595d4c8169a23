"""What a demand sweep runs: its cells (controller, density, demand), its clock, and its sizes.

A demand is flights per hour per 100 km²: on a random airspace of A km² the stream departs
``demand * A / 100`` flights per hour; on a map the same total, spread over its vertiports by
the map's demand weights. Each demand flies in its own UAV slot count, sized as the M/G/inf
queue that a stream without slot limits is: the UAVs airborne at once are Poisson with mean
``a = rate x mean trip time`` (any trip-time law), so ``a + SLOT_SIGMAS sqrt(a) + SLOT_MARGIN``
slots hold them but for ~1e-6 of the time (and a flight that finds none waits and is counted,
``airspace.slots``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from jaxuam.config import EnvLimits, EnvParams
from jaxuam.control.planner import setup_bytes
from jaxuam.evaluation.demand import DemandTimes
from jaxuam.evaluation.tally import min_flight_time_s
from jaxuam.runtime import sizing
from jaxuam.sweep.spec import Density, SweepSpec, base_params, split_controller

DEFAULT_DEMANDS = "250,500,1000,2000,4000"
"""Flights per hour per 100 km² of the default demand sweep: about 7, 14, 28, 56 and 107 UAVs
airborne at once in 10 km x 10 km (mean flights of ~104 s); MVP's success first falls below 0.95
between 2000 and 4000 (measured), so the range holds every default cell's capacity."""

DEFAULT_HOURS = 0.5
"""Measured hours of flight per airspace (after the warm-up)."""

DEFAULT_WARMUP_H = 0.1
"""Warm-up hours discarded: 6 min, about four mean trip times of 10 km x 10 km, after which the
airborne count has reached its steady state (an M/G/inf queue is in steady state once the
oldest flight in the air departed after the start)."""

DEFAULT_EPISODES = 16
"""Airspaces per cell: the intervals come from the variation between airspaces."""

DEFAULT_CONTROLLERS = ("ddpg", "mvp", "mvp_radar", "planner")
"""The controllers of a demand sweep unless ``--controllers`` says otherwise: the learned pilot,
MVP with full and with the pilot's information, the planner. The default sweep of these four took
9.5 min on the 2-core machine (estimated 12.8); all six estimate 18.8 min, too near the 15 min a
default may take, and straight flight and APF fail well below the range."""

MAX_RUN_HOURS = 24.0
"""The longest run an airspace may fly, warm-up and measured hours together: a day of traffic
(86,400 steps of 1 s; far longer is a typo, and 1e306 hours is no count of steps)."""

MIN_EXPECTED_FLIGHTS = 1.0
"""The flights a cell's airspaces must expect to start in the measured window, together: fewer
measures nothing (the Poisson mean: demand x area x measured hours x airspaces)."""

MIN_EPISODES = 2
"""Fewest airspaces per cell: an interval by airspace needs at least two."""

SLOT_SIGMAS = 5.0
SLOT_MARGIN = 4
"""UAV slots above the mean airborne count (module docstring)."""

FLIGHT_SIGMAS = 6.0
FLIGHT_MARGIN = 16
"""Stream slots above the expected flights of a run (``stream.Stream.short`` if too few)."""

TRIP_TIME_FACTOR = 1.2
"""Mean flight time over the straight trip's least flight time, for sizing only (detours and
avoidance): measured 1.06-1.10 for MVP and the planner at every default density and demand
(104-107 s against 97 s); the rest is room."""

MAX_SLOTS = 512
"""Most UAV slots of one airspace: the pairs are dense, (U, U) per step."""

SLOT_STEP_S = 3.3e-6
"""Seconds per UAV slot-step (to the cap) on one device of this 2-core machine, for the estimate:
the default demand sweep's 157 million on two devices ran 261 s (with the 64-flight departure
window of ``airspace.slots``; 200 s with 16)."""

COMPILE_S_PER_PROGRAM = 10.0
"""Seconds to compile one program (a demand's reset, or its flight of one controller), for the
estimate: the default demand sweep's 15 compiled in 144 s."""


@dataclass(frozen=True)
class DemandSpec:
    """A sustained-demand sweep.

    Attributes:
        sweep: the airspace, densities, controllers, seed and placement (its ``ns`` unused).
        demands: flights per hour per 100 km², ascending.
        hours: measured hours per airspace; ``warmup_h`` hours before them are discarded.
        episodes: airspaces per cell.
    """

    sweep: SweepSpec
    demands: tuple[float, ...]
    hours: float = DEFAULT_HOURS
    warmup_h: float = DEFAULT_WARMUP_H
    episodes: int = DEFAULT_EPISODES

    @property
    def params(self) -> EnvParams:
        """The sweep's base params (their physics: the time step and an episode's length)."""
        return base_params(self.sweep)

    @property
    def times(self) -> DemandTimes:
        """The run's clock in steps."""
        ph = self.params.physics
        dt = float(ph.dt_s)
        warm = round(self.warmup_h * 3600.0 / dt)
        return DemandTimes(warm, warm + round(self.hours * 3600.0 / dt), int(ph.max_steps))

    @property
    def area_100km2(self) -> float:
        """The airspace's area in units of 100 km²."""
        return self.sweep.area_m2 / 1e8

    def rate_per_step(self, demand: float) -> float:
        """Departures per step of the whole airspace at ``demand``."""
        return demand * self.area_100km2 / 3600.0 * float(self.params.physics.dt_s)

    def mean_trip_s(self) -> float:
        """The mean flight time the slots are sized with (``TRIP_TIME_FACTOR``), seconds."""
        ph = self.params.physics
        scene = self.sweep.scene
        rng = np.random.default_rng(0)
        if scene is not None:
            ports = np.asarray(scene.vertiports, np.float64)
            w = np.asarray(scene.weights, np.float64)
            o = rng.choice(len(ports), 4096, p=w / w.sum())
            d = rng.choice(len(ports), 4096, p=w / w.sum())
            trips = (ports[d] - ports[o])[o != d]
        else:
            lim = self.sweep.limits
            lo, hi = lim.edge_margin_m, np.asarray(lim.extent_m) - lim.edge_margin_m
            a, b = rng.uniform(lo, hi, (2, 8192, 2))
            trips = b - a
            trips = trips[np.linalg.norm(trips, axis=-1) >= float(self.params.scenario.min_trip_m)]
        return TRIP_TIME_FACTOR * float(np.mean(min_flight_time_s(trips, ph)))

    def slots(self, demand: float) -> int:
        """UAV slots of an airspace at ``demand`` (module docstring)."""
        a = self.rate_per_step(demand) / float(self.params.physics.dt_s) * self.mean_trip_s()
        return max(1, math.ceil(a + SLOT_SIGMAS * math.sqrt(a) + SLOT_MARGIN))

    def n_flights(self, demand: float) -> int:
        """Stream slots of an airspace at ``demand``: the flights of the whole run and a margin."""
        mean = self.rate_per_step(demand) * self.times.cap_steps
        return max(1, math.ceil(mean + FLIGHT_SIGMAS * math.sqrt(mean) + FLIGHT_MARGIN))

    def limits(self, demand: float) -> EnvLimits:
        """The limits an airspace at ``demand`` flies in: its slots, dense pairs."""
        return dataclasses.replace(self.sweep.limits, max_uavs=self.slots(demand), neighbours=None)

    def cells(self) -> list[tuple[str, Density, float]]:
        """Every (controller, density, demand) cell, controller-major."""
        return [(c, d, r) for c in self.sweep.controllers for d in self.sweep.densities
                for r in self.demands]

    @property
    def airspaces(self) -> int:
        """Airspaces of the whole sweep, every controller's."""
        return len(self.cells()) * self.episodes

    def slot_steps(self) -> float:
        """UAV slot-steps of the whole sweep if every run lasts to its cap (an upper bound)."""
        steps = self.times.cap_steps
        per = sum(self.slots(r) for r in self.demands) * steps
        return per * self.episodes * len(self.sweep.densities) * len(self.sweep.controllers)


def check_demand_spec(spec: DemandSpec) -> None:
    """``ValueError`` for a demand sweep that cannot run, before anything compiles."""
    if not spec.demands or any(not math.isfinite(r) or r <= 0 for r in spec.demands):
        raise ValueError(f"--demand must be flights per hour per 100 km^2 > 0 (0 flies nothing), "
                         f"got {list(spec.demands)}")
    if list(spec.demands) != sorted(set(spec.demands)):
        raise ValueError(f"--demand must list each demand once, ascending, got {list(spec.demands)}")
    if not (math.isfinite(spec.hours) and spec.hours > 0):
        raise ValueError(f"--hours must be > 0, got {spec.hours}")
    if not (math.isfinite(spec.warmup_h) and spec.warmup_h >= 0):
        raise ValueError(f"--warmup must be >= 0 hours, got {spec.warmup_h}")
    if spec.hours + spec.warmup_h > MAX_RUN_HOURS:
        raise ValueError(f"--warmup {spec.warmup_h:g} + --hours {spec.hours:g}: a run may fly at "
                         f"most {MAX_RUN_HOURS:g} h")
    if spec.times.horizon_steps <= spec.times.warmup_steps:
        raise ValueError(f"--hours {spec.hours} is shorter than one time step")
    if spec.episodes < MIN_EPISODES:
        raise ValueError(f"--episodes must be >= {MIN_EPISODES} for a demand sweep (an interval "
                         f"by airspace needs two), got {spec.episodes}")
    expected = min(spec.demands) * spec.area_100km2 * spec.hours * spec.episodes
    if expected < MIN_EXPECTED_FLIGHTS:
        raise ValueError(f"--demand {min(spec.demands):g} over --hours {spec.hours:g} in "
                         f"{spec.episodes} airspaces of {spec.area_100km2 * 100:g} km^2 expects "
                         f"{expected:.2g} measured flights per cell, fewer than "
                         f"{MIN_EXPECTED_FLIGHTS:g}: give more demand, --hours or --episodes")
    if spec.sweep.scene is None and spec.sweep.placement != "uniform":
        raise ValueError("a demand sweep places obstacles uniformly (--placement uniform): along "
                         "trips has no meaning when the trips come and go")
    if spec.sweep.scene is not None and any(d.static or d.dynamic or d.ppz
                                            for d in spec.sweep.densities):
        raise ValueError("a demand sweep on a map flies the map's own zones: give --static, "
                         "--dynamic and --ppz 0 (zones drawn on top are not kept clear of its "
                         "vertiports)")
    top = spec.slots(max(spec.demands))
    if top > MAX_SLOTS:
        raise ValueError(f"--demand {max(spec.demands):g} needs {top} UAV slots per airspace, more "
                         f"than the {MAX_SLOTS} a dense airspace allows; give a lower demand or a "
                         "smaller --area")


def estimate(spec: DemandSpec, n_devices: int) -> tuple[float, float]:
    """(bytes of memory, seconds of compiling and flying) of the sweep on ``n_devices``."""
    per_airspace, planner = 0.0, "planner" in {split_controller(c)[0]
                                                for c in spec.sweep.controllers}
    rows = len(spec.sweep.densities) * spec.episodes
    for r in spec.demands:
        u, f = spec.slots(r), spec.n_flights(r)
        # Pair state and per-step temporaries (U, U + entities), the flight records and streams,
        # the planner's routes (24 waypoints per flight) and route graphs.
        here = 12 * u * (u + sizing.entity_slots(spec.limits(r))) * 4 + 80 * f
        if planner:
            here += f * 24 * 2 * 4 + setup_bytes(spec.limits(r), f)
        per_airspace = max(per_airspace, here)
    programs = len(spec.demands) * (1 + len(spec.sweep.controllers))
    # The process and its programs (one loop each), as a capacity sweep's.
    need = sizing.SWEEP_RUNTIME_BYTES + sizing.SWEEP_LOOP_BYTES * programs + 2 * rows * per_airspace
    seconds = spec.slot_steps() * SLOT_STEP_S / n_devices + programs * COMPILE_S_PER_PROGRAM
    return need, seconds
