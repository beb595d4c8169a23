"""The capacity sweep: every cell (N UAVs x density x controller x episode) in one jitted call.

Layout of the batch. Each controller gets its own slice of airspaces, so no airspace pays for
another controller's computation (a ``vmap`` over a ``switch`` would compute every branch). The
slices are padded to a multiple of the device count and interleaved so that every device holds
an equal share of every slice; ``shard_map`` then runs, on each device, one ``while_loop`` that
steps each slice under its own ``lax.cond`` until every UAV of that slice has ended (or 800
steps). Counts of UAVs and obstacles are per-airspace data; the shapes are the maxima.

The same (N, density, episode) draws the same airspace for every controller (its key depends on
those and the seed only), so the controllers are compared on identical episodes, and the result
of a cell does not depend on which other cells are in the sweep; its counts do not depend on the
device count either (see ``make_sweep`` for the last float bits).
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxuam import control
from jaxuam.airspace.env import AirspaceEnv
from jaxuam.airspace.state import ABSENT, ARRIVED, COLLIDED, ENTERED_PPZ, EXITED, TIMED_OUT
from jaxuam.config import EnvLimits, EnvParams, make_stage, validate
from jaxuam.stats import poisson_interval, wilson_interval

CONTROLLERS = ("ddpg", "straight", "apf", "mvp")
DEFAULT_NS = "1..20"
DEFAULT_STATIC = "0,15,30"
DEFAULT_DYNAMIC = "0,2,4"
DEFAULT_PPZ = "0"
"""The default sweep: N = 1..20 and three densities of scenario 2 (no PPZs): none, 15 static and
2 dynamic obstacles, 30 and 4 (placed uniformly, 15 static obstacles block about 10% of
straight trips)."""

PLACEMENTS = ("uniform", "trip")
"""Where a sweep's obstacles and PPZs go (``SweepSpec.placement``)."""
"""Controllers a sweep can compare (``jaxuam.control``)."""

LOS_SEPARATION_M = 150.0
"""Loss of separation: two UAVs closer than this, metres (about 500 ft, the horizontal size of the
near-mid-air-collision volume of manned aviation; three times the 50 m collision distance)."""

COMPACT_FACTORS = (2, 8)
"""A controller slice shrinks to 1/2, then 1/8 of its airspaces once its live ones fit (see
``make_sweep``). More stages compile more copies of the step; these two pay for themselves."""

PROGRESS_EVERY_STEPS = 25
"""The running sweep reports its step to the host this often."""

EFFICIENCY_DIGITS = 4
"""Decimals of the reported path efficiency."""

MAX_ZONE_SHARE = 0.5
"""A density whose safety zones would cover more than this share of the usable airspace is
refused: origins and destinations could not be kept clear of them (placement would drop many)."""

DEFAULT_THRESHOLDS = (0.8, 0.95)
"""Capacity thresholds on the lower 95% bound of UAV success (the paper's level, and a strict one)."""


# ---------------------------------------------------------------------------------------------
# The sweep's definition and its command-line syntax
# ---------------------------------------------------------------------------------------------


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
        controllers: names from ``CONTROLLERS``.
        episodes: airspaces per cell.
        area_m: side of the square airspace, metres.
        seed: PRNG seed of the episodes.
        placement: ``"uniform"`` (obstacles and PPZs anywhere in the airspace: a density that
            does not depend on N) or ``"trip"`` (along the UAVs' trips, as in training: with
            few UAVs all obstacles crowd onto their few trips).
    """

    ns: tuple[int, ...]
    densities: tuple[Density, ...]
    controllers: tuple[str, ...]
    episodes: int = 200
    area_m: float = 10_000.0
    seed: int = 0
    placement: str = "uniform"

    @property
    def limits(self) -> EnvLimits:
        """The static shape maxima of the sweep."""
        return EnvLimits(
            max_uavs=max(self.ns),
            max_static=max(d.static for d in self.densities),
            max_dynamic=max(d.dynamic for d in self.densities),
            max_ppz=max(d.ppz for d in self.densities),
            area_m=self.area_m,
        )

    def cells(self) -> list[tuple[str, Density, int]]:
        """Every (controller, density, N) cell, controller-major."""
        return [(c, d, n) for c in self.controllers for d in self.densities for n in self.ns]


def base_params(spec: SweepSpec) -> EnvParams:
    """The scenario-2 (``swarm``) params with the sweep's maxima as counts (for validation)."""
    lim = spec.limits
    _, params = make_stage(
        "swarm",
        limits_overrides=dataclasses.asdict(lim),
        scenario_overrides={"n_uavs": lim.max_uavs, "n_static": lim.max_static,
                            "n_dynamic": lim.max_dynamic, "n_ppz": lim.max_ppz,
                            "uniform_placement": int(spec.placement == "uniform")},
    )
    return params


def check_spec(spec: SweepSpec) -> None:
    """Raise ``ValueError`` for a sweep that cannot run, before anything compiles."""
    unknown = [c for c in spec.controllers if c not in CONTROLLERS]
    if unknown or not spec.controllers:
        raise ValueError(f"unknown controller(s) {unknown}; choose from {', '.join(CONTROLLERS)}")
    if len(set(spec.densities)) != len(spec.densities):
        raise ValueError(f"a density is listed twice: {', '.join(d.label for d in spec.densities)}")
    if len(set(spec.controllers)) != len(spec.controllers):
        raise ValueError(f"controllers listed twice: {', '.join(spec.controllers)}")
    if spec.placement not in PLACEMENTS:
        raise ValueError(f"unknown placement {spec.placement!r}; choose from {', '.join(PLACEMENTS)}")
    if spec.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {spec.episodes}")
    params = base_params(spec)
    validate(spec.limits, params)
    ph, sc = params.physics, params.scenario
    usable_m2 = spec.limits.usable_m**2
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


# ---------------------------------------------------------------------------------------------
# The batch: which airspace goes where
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Batch:
    """Host-side description of the global batch (numpy arrays of length ``B``).

    ``local_sizes[c]`` airspaces of controller ``c`` sit on every device, one after the other;
    device ``d`` holds rows ``[d * L, (d + 1) * L)`` with ``L = sum(local_sizes)``.
    """

    keys: np.ndarray  # (B, 2) uint32 PRNG keys
    counts: np.ndarray  # (B, 4) int32: n_uavs, n_static, n_dynamic, n_ppz
    cell: np.ndarray  # (B,) index into spec.cells()
    episode: np.ndarray  # (B,) episode number within its cell
    valid: np.ndarray  # (B,) False for padding
    local_sizes: tuple[int, ...]
    n_devices: int


def episode_key(seed: int, n: int, density: Density, episode: int) -> np.ndarray:
    """The PRNG key of one airspace; independent of the controller and of the other cells."""
    key = jax.random.PRNGKey(seed)
    for v in (n, density.static, density.dynamic, density.ppz, episode):
        key = jax.random.fold_in(key, v)
    return np.asarray(key)


def build_batch(spec: SweepSpec, n_devices: int) -> Batch:
    """Lay out every cell's episodes over controller slices and devices."""
    cells = spec.cells()
    keys_of = {}
    for _, d, n in cells:
        if (d, n) not in keys_of:
            keys_of[(d, n)] = np.stack(
                [episode_key(spec.seed, n, d, e) for e in range(spec.episodes)]
            )
    per_ctrl = []
    for c in spec.controllers:
        idx = [i for i, cell in enumerate(cells) if cell[0] == c]
        cell_ids = np.repeat(np.array(idx), spec.episodes)
        episodes = np.tile(np.arange(spec.episodes), len(idx))
        keys = np.concatenate([keys_of[(cells[i][1], cells[i][2])] for i in idx])
        counts = np.repeat(
            np.array([[cells[i][2], cells[i][1].static, cells[i][1].dynamic, cells[i][1].ppz]
                      for i in idx], np.int32), spec.episodes, axis=0)
        local = math.ceil(len(cell_ids) / n_devices)
        pad = local * n_devices - len(cell_ids)
        valid = np.concatenate([np.ones(len(cell_ids), bool), np.zeros(pad, bool)])
        take = np.concatenate([np.arange(len(cell_ids)), np.full(pad, len(cell_ids) - 1)])
        per_ctrl.append((local, {"keys": keys[take], "counts": counts[take], "cell": cell_ids[take],
                                 "episode": episodes[take], "valid": valid}))
    rows = {"keys": [], "counts": [], "cell": [], "episode": [], "valid": []}
    for dev in range(n_devices):
        for local, arrays in per_ctrl:
            for name, arr in arrays.items():
                rows[name].append(arr[dev * local:(dev + 1) * local])
    return Batch(
        keys=np.concatenate(rows["keys"]).astype(np.uint32),
        counts=np.concatenate(rows["counts"]).astype(np.int32),
        cell=np.concatenate(rows["cell"]),
        episode=np.concatenate(rows["episode"]),
        valid=np.concatenate(rows["valid"]),
        local_sizes=tuple(p[0] for p in per_ctrl),
        n_devices=n_devices,
    )


# ---------------------------------------------------------------------------------------------
# The jitted call
# ---------------------------------------------------------------------------------------------


def controller_fn(name: str, hidden: tuple[int, ...]) -> Callable:
    """``(state, obs, params, actor_params) -> action`` of one airspace, for a controller name."""
    if name == "ddpg":
        return control.make_ddpg_controller(hidden)
    base = {"straight": control.straight, "apf": control.apf, "mvp": control.mvp}[name]
    return lambda state, obs, params, actor_params: base(state, obs, params)


def _slice_actions(name: str, hidden: tuple[int, ...], params0: EnvParams) -> Callable:
    """``(states, obs, counts, actor_params) -> actions`` for a whole controller slice.

    The policy acts on all the slice's observations in one matrix product per layer; the
    baselines are vmapped over airspaces.
    """
    if name == "ddpg":
        from jaxuam.agents.networks import Actor

        actor = Actor(hidden=tuple(hidden))
        return lambda states, obs, counts, ap: actor.apply(ap, obs)
    one = controller_fn(name, hidden)
    return jax.vmap(lambda s, o, c, ap: one(s, o, _with_counts(params0, c), ap),
                    in_axes=(0, 0, 0, None))


def _with_counts(params: EnvParams, counts: jax.Array) -> EnvParams:
    """``params`` with one airspace's entity counts (``counts``: n_uavs, n_static, n_dyn, n_ppz)."""
    sc = params.scenario.replace(
        n_uavs=counts[0], n_static=counts[1], n_dynamic=counts[2], n_ppz=counts[3]
    )
    return params.replace(scenario=sc)


def los_step(in_los: jax.Array, pos: jax.Array, flying: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Losses of separation of one airspace after a step, counted once per pair-event.

    ``in_los`` (U, U) bool: pairs (upper triangle) in loss of separation after the last step;
    ``pos`` (U, 2) positions after this step, metres; ``flying`` (U,) UAVs that flew this step.
    Returns the new ``in_los`` and the number of pairs that entered a loss of separation now.
    """
    n = pos.shape[0]
    px, py = pos[:, 0], pos[:, 1]
    sep_sq = (px[:, None] - px[None, :]) ** 2 + (py[:, None] - py[None, :]) ** 2
    upper = jnp.triu(jnp.ones((n, n), bool), k=1)
    now = (sep_sq < LOS_SEPARATION_M**2) & flying[:, None] & flying[None, :] & upper
    return now, jnp.sum(now & ~in_los, dtype=jnp.int32)


def make_sweep(spec: SweepSpec, hidden: tuple[int, ...], local_sizes: tuple[int, ...],
               devices: list, progress: Callable[[int, int, int, int], None] | None = None,
               max_steps: int | None = None):
    """Build the jitted ``sweep(keys, counts, actor_params) -> dict`` over all devices.

    ``keys`` (B, 2) and ``counts`` (B, 4) follow ``build_batch``'s layout; ``actor_params`` is the
    policy (used by the ``ddpg`` slice only). The result holds, per airspace: ``status``,
    ``collided_uav``, ``collided_obstacle``, ``flight_steps`` and ``flown_m`` (U,); ``origin``,
    ``dest`` (U, 2); ``placed`` (3,) the static, dynamic and PPZ entities actually placed;
    ``los_events`` (pairs entering a loss of separation) and ``steps``.
    ``progress(device, slice, step, flying)`` is called from inside the loops every
    ``PROGRESS_EVERY_STEPS`` steps (``slice``: index of the controller). ``max_steps`` cuts the
    episodes short (benchmarks only; default: the model's 800 steps).

    The controller slices run one after the other, each in its own ``while_loop`` that stops once
    no UAV of the slice flies. When few airspaces are left (a UAV hovering until the 800-step
    time-out keeps a whole slice going), the live ones are gathered into smaller buffers
    (``COMPACT_FACTORS``) that finish the run.

    Determinism: the results are the same on any number of devices (tested; measured bit for bit
    on 1 and 2 devices over 18,000 UAV flights, flown distances included). An earlier layout, all
    slices in one loop under ``lax.cond``, differed between 1 and 2 devices in the last float bit
    of some positions; XLA compiles a program's float arithmetic in ways that can differ with its
    structure, so the path efficiency is still reported rounded to ``EFFICIENCY_DIGITS`` decimals.
    """
    limits = spec.limits
    env = AirspaceEnv(limits)
    params0 = base_params(spec)
    max_steps = int(params0.physics.max_steps) if max_steps is None else max_steps
    n_uav = limits.max_uavs
    ctrls = [_slice_actions(c, hidden, params0) for c in spec.controllers]
    offsets = np.concatenate([[0], np.cumsum(local_sizes)])

    def reset_one(key, counts):
        p = _with_counts(params0, counts)
        obs, state = env.reset(key, p)
        zf = jnp.zeros((n_uav,), jnp.float32)
        zb = jnp.zeros((n_uav,), bool)
        acc = {
            "flown_m": zf, "flight_steps": jnp.zeros((n_uav,), jnp.int32),
            "collided_uav": zb, "collided_obstacle": zb,
            "in_los": jnp.zeros((n_uav, n_uav), bool), "los_events": jnp.zeros((), jnp.int32),
        }
        return obs, state, acc

    def step_one(obs, state, acc, counts, action):
        p = _with_counts(params0, counts)
        obs2, state2, _, _, _, info = env.step(None, state, action, p)
        flying = state.flying
        dx = state2.pos[:, 0] - state.pos[:, 0]
        dy = state2.pos[:, 1] - state.pos[:, 1]
        in_los, new_los = los_step(acc["in_los"], state2.pos, flying)
        acc = {
            "flown_m": acc["flown_m"] + jnp.where(flying, jnp.sqrt(dx * dx + dy * dy), 0.0),
            "flight_steps": acc["flight_steps"] + flying.astype(jnp.int32),
            "collided_uav": acc["collided_uav"] | info["collided_uav"],
            "collided_obstacle": acc["collided_obstacle"]
            | info["collided_static"] | info["collided_dynamic"],
            "in_los": in_los,
            "los_events": acc["los_events"] + new_los,
        }
        return obs2, state2, acc

    v_reset = jax.vmap(reset_one)
    v_step = jax.vmap(step_one)

    def live(sl) -> jax.Array:
        """(L,) airspaces of a slice with a UAV still flying."""
        return jnp.any(sl[1].flying, axis=-1)

    def steps_until(sl, t, ctrl, c, actor_params, device, cap):
        """Step a slice until no UAV flies, ``max_steps``, or (``cap``) its live airspaces fit."""

        def cond(carry):
            t, sl = carry
            n_live = jnp.sum(live(sl), dtype=jnp.int32)
            go = (t < max_steps) & (n_live > 0)
            return go if cap is None else go & (n_live > cap)

        def body(carry):
            t, (obs, state, acc, counts) = carry
            action = ctrl(state, obs, counts, actor_params)
            sl = (*v_step(obs, state, acc, counts, action), counts)
            t = t + 1
            if progress is not None:
                flying = jnp.sum(sl[1].flying, dtype=jnp.int32)
                jax.lax.cond(
                    t % PROGRESS_EVERY_STEPS == 0,
                    lambda: jax.debug.callback(progress, device, c, t, flying),
                    lambda: None,
                )
            return t, sl

        return jax.lax.while_loop(cond, body, (t, sl))

    def run_slice(ctrl, c, sl, actor_params, device):
        """All episodes of one controller slice, compacted toward the end.

        The slice steps until its live airspaces fit in the next buffer size (its size over each
        of ``COMPACT_FACTORS``); those are gathered into that buffer, which goes on the same way,
        and the results are put back.
        """
        n = sl[0].shape[0]
        caps = sorted({-(-n // f) for f in COMPACT_FACTORS if -(-n // f) < n}, reverse=True)

        def go(sl, t, caps):
            if not caps:
                return steps_until(sl, t, ctrl, c, actor_params, device, None)
            t, sl = steps_until(sl, t, ctrl, c, actor_params, device, caps[0])
            idx = jnp.argsort(~live(sl), stable=True)[:caps[0]]  # the live airspaces first
            small = jax.tree_util.tree_map(lambda x: x[idx], sl)
            t, small = go(small, t, caps[1:])
            return t, jax.tree_util.tree_map(lambda x, y: x.at[idx].set(y), sl, small)

        return go(sl, jnp.zeros((), jnp.int32), caps)

    def local(keys, counts, actor_params):
        slices = []
        for c in range(len(ctrls)):
            sl = slice(int(offsets[c]), int(offsets[c + 1]))
            slices.append((*v_reset(keys[sl], counts[sl]), counts[sl]))
        device = jax.lax.axis_index("d")
        done = []
        t_end = jnp.zeros((), jnp.int32)
        for c, (ctrl, sl) in enumerate(zip(ctrls, slices, strict=True)):
            t, sl = run_slice(ctrl, c, sl, actor_params, device)
            done.append(sl)
            t_end = jnp.maximum(t_end, t)
        sls = done
        t = t_end
        out = {k: jnp.concatenate([s[2][k] for s in sls]) for k in sls[0][2] if k != "in_los"}
        out["status"] = jnp.concatenate([s[1].status for s in sls])
        out["origin"] = jnp.concatenate([s[1].origin for s in sls])
        out["dest"] = jnp.concatenate([s[1].dest for s in sls])
        out["placed"] = jnp.concatenate([jnp.stack(
            [jnp.sum(s[1].static_active, axis=-1), jnp.sum(s[1].dyn_active, axis=-1),
             jnp.sum(s[1].ppz_active, axis=-1)], axis=-1) for s in sls])
        out["steps"] = jnp.broadcast_to(t, out["status"].shape[:1])
        return out

    mesh = Mesh(np.array(devices), ("d",))
    batch_spec = PartitionSpec("d")
    sharded = jax.shard_map(
        local, mesh=mesh, in_specs=(batch_spec, batch_spec, PartitionSpec()),
        out_specs=batch_spec, check_vma=False,
    )
    return jax.jit(sharded), NamedSharding(mesh, batch_spec)


def run_batch(spec: SweepSpec, actor_params, hidden: tuple[int, ...], devices: list | None = None,
              progress: Callable[[int, int, int, int], None] | None = None,
              ) -> tuple[Batch, dict[str, np.ndarray], dict[str, float]]:
    """Compile and run the sweep; returns the batch layout, per-airspace outcomes and timings (s)."""
    import time

    devices = list(devices if devices is not None else jax.devices())
    batch = build_batch(spec, len(devices))
    fn, sharding = make_sweep(spec, hidden, batch.local_sizes, devices, progress)
    keys = jax.device_put(batch.keys, sharding)
    counts = jax.device_put(batch.counts, sharding)
    t0 = time.perf_counter()
    compiled = fn.lower(keys, counts, actor_params).compile()
    t1 = time.perf_counter()
    out = compiled(keys, counts, actor_params)
    out = jax.tree_util.tree_map(np.asarray, out)
    t2 = time.perf_counter()
    return batch, out, {"compile_s": t1 - t0, "run_s": t2 - t1}


# ---------------------------------------------------------------------------------------------
# From per-airspace outcomes to per-cell statistics
# ---------------------------------------------------------------------------------------------


def _rate(k: int, n: int) -> dict:
    lo, hi = wilson_interval(int(k), int(n))
    return {"rate": k / n if n else float("nan"), "ci95": [lo, hi], "count": int(k)}


def cell_stats(spec: SweepSpec, batch: Batch, out: dict[str, np.ndarray]) -> list[dict]:
    """One row per cell: every rate with its Wilson 95% interval, LoS per flight hour, efficiency."""
    dt_s = float(base_params(spec).physics.dt_s)
    arrival_m = float(base_params(spec).physics.arrival_radius_m)
    rows = []
    for ci, (ctrl, dens, n) in enumerate(spec.cells()):
        # The cell's airspaces in episode order, whatever the device layout, so that float sums
        # below add in the same order on any number of devices.
        sel = np.flatnonzero((batch.cell == ci) & batch.valid)
        sel = sel[np.argsort(batch.episode[sel], kind="stable")]
        status = out["status"][sel]
        present = status != ABSENT
        flights = int(present.sum())
        arrived = status == ARRIVED
        collided = status == COLLIDED
        hit_uav = collided & out["collided_uav"][sel]
        hit_obstacle = collided & ~out["collided_uav"][sel]
        all_arrived = np.all(arrived | ~present, axis=1)
        flight_h = float(out["flight_steps"][sel][present].sum()) * dt_s / 3600.0
        los = int(out["los_events"][sel].sum())
        trip = np.linalg.norm(out["dest"][sel] - out["origin"][sel], axis=-1)
        flown = out["flown_m"][sel].astype(np.float64)
        eff = np.clip(trip - arrival_m, 0.0, None)[arrived] / np.maximum(flown[arrived], 1e-6)
        ftime = out["flight_steps"][sel][arrived] * dt_s
        los_lo, los_hi = poisson_interval(los, flight_h)
        rows.append({
            "controller": ctrl, "density": dens.label, "n_static": dens.static,
            "n_dynamic": dens.dynamic, "n_ppz": dens.ppz, "n_uavs": n,
            "episodes": len(sel), "uav_flights": flights,
            "success": _rate(arrived.sum(), flights),
            "collision": _rate(collided.sum(), flights),
            "collision_uav": _rate(hit_uav.sum(), flights),
            "collision_obstacle": _rate(hit_obstacle.sum(), flights),
            "ppz_entry": _rate((status == ENTERED_PPZ).sum(), flights),
            "exit": _rate((status == EXITED).sum(), flights),
            "timeout": _rate((status == TIMED_OUT).sum(), flights),
            "all_arrived": _rate(all_arrived.sum(), len(all_arrived)),
            # Mean entities actually placed per airspace (placement leaves out an entity that has
            # no candidate spot clear of every origin and destination).
            "placed_static": float(out["placed"][sel][:, 0].mean()),
            "placed_dynamic": float(out["placed"][sel][:, 1].mean()),
            "placed_ppz": float(out["placed"][sel][:, 2].mean()),
            "los_events": los, "flight_hours": flight_h,
            "los_per_flight_hour": los / flight_h if flight_h > 0 else float("nan"),
            "los_per_flight_hour_ci95": [los_lo, los_hi],
            # Rounded to the precision it is reported with (see make_sweep on float bits).
            "path_efficiency": round(float(eff.mean()), EFFICIENCY_DIGITS) if eff.size else float("nan"),
            "mean_flight_time_s": float(ftime.mean()) if ftime.size else float("nan"),
        })
    return rows


def capacity(rows: list[dict], threshold: float) -> dict[tuple[str, str], int]:
    """Per (controller, density): the capacity, in UAVs per airspace.

    The largest N up to which the lower 95% bound on UAV success stays at or above ``threshold``
    (every swept N up to it qualifies); 0 if the smallest swept N already fails.
    """
    out: dict[tuple[str, str], int] = {}
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["controller"], r["density"]), []).append(r)
    for key, group in groups.items():
        cap = 0
        for r in sorted(group, key=lambda r: r["n_uavs"]):
            if r["success"]["ci95"][0] < threshold:
                break
            cap = r["n_uavs"]
        out[key] = cap
    return out


def flat_row(row: dict) -> dict:
    """A cell row flattened for CSV: ``success`` becomes ``success``, ``success_lo``, ``success_hi``."""
    flat = {}
    for k, v in row.items():
        if isinstance(v, dict) and "rate" in v:
            flat[k] = v["rate"]
            flat[f"{k}_lo"], flat[f"{k}_hi"] = v["ci95"]
        elif isinstance(v, list):
            flat[f"{k}_lo"], flat[f"{k}_hi"] = v
        else:
            flat[k] = v
    return flat
