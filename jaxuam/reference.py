"""A second, deliberately plain implementation of the airspace step: numpy / Python floats, loops.

This module re-implements the rules of ``jaxuam.airspace`` (the module docstrings of
``dynamics``, ``events``, ``sensing``, ``reward`` and ``env`` state them) the way a researcher
would write them first: one airspace at a time, float64 (Python floats), explicit ``for`` loops
over UAVs and entities, plain ``math``. It does not call any ``jaxuam.airspace`` function and it
does not import jax; the only thing it reads from the JAX side is the numbers of an ``EnvParams``
(and ``EnvLimits.area_m`` and ``EnvLimits.obs_layout``). Two uses:

* **a test oracle**: ``tests/test_reference.py`` steps the jitted float32 ``AirspaceEnv`` and this
  model side by side from the same state with the same actions and checks that positions,
  velocities, statuses, event flags, rewards and observations agree over whole episodes;
* **a baseline for the benchmark**: ``rollout`` runs one airspace for many steps under a
  controller, the speed of a straightforward Python simulator.

**Reset is not re-implemented.** A reset is a random draw, and the draw is defined by JAX's
counter-based PRNG (``jax.random.split`` / ``uniform`` / ``permutation`` on threefry keys):
reproducing it in numpy would mean re-implementing threefry and every JAX sampling routine bit for
bit, which tests nothing about the simulator's rules. What matters for the rules -- that every
step of an episode does what the docstrings say -- is checked by starting both models from the
*same* JAX reset state (``state_from_jax``) and comparing from there. (What reset promises --
origins spaced apart, endpoints clear of every zone -- is a property of one state, not of the
step rules, and is checked on the JAX reset itself.)

Step rules, as implemented below (``U`` UAV slots, ``dt`` the step):

1. *Action*: a UAV whose action has a NaN or infinite component gets the action (0, 0) and is
   flagged ``bad_action`` (only reported for UAVs flying at the start of the step); otherwise
   each component is clipped to [-1, 1].
2. *Kinematics* (only UAVs flying at the start of the step move): ``a = action * max_accel``,
   ``v' = v + a dt`` with its norm clipped to ``max_speed``, ``x' = x + (v + v') / 2 dt``.
3. *Dynamic obstacles*: ``offset' = offset + dir * speed * dt``; passing an end of the path by
   ``e`` metres puts the obstacle ``e`` metres back inside and flips ``dir`` (repeated while it is
   outside, which only matters for a path shorter than one step).
4. *Events* (swept: every body moves in a straight line from its start to its end position --
   a dynamic obstacle that turned back in two, via the path end -- and the check uses the
   separation at closest approach over the step), for UAVs flying at the start
   of the step: collision (< obstacle safety to an active static or dynamic obstacle, or to
   another UAV flying at the start of the step), PPZ entry (< PPZ safety to an active PPZ),
   exit (end position outside ``[0, area]^2``), arrival (< arrival radius to the destination),
   time-out (step count reaches ``max_steps``). The first of that list decides the new status.
5. *Sensing* of the state after the step: per UAV, the nearest of the active static obstacles,
   active dynamic obstacles and other UAVs still flying after the step, and the nearest active PPZ;
   ``closeness = clip(1 - (distance - safety) / range, 0, 1)``, 0 when there is none.
6. *Reward* (paper Eq. 8), only for UAVs flying at the start of the step, else 0:
   ``R1 arrived + R2 exited + R3 collided + R4 ppz + destination term + R6 + R7`` with the
   destination term Eq. 7 (dot product of the unit vector to the destination at the start of the
   step and the unit displacement), Eq. 6 (distance to the destination after the step) or the
   progress term (distance to the destination before minus after the step, over
   ``max_speed dt``, minus ``progress_beta``) by ``reward.kind``, and
   ``R6 / R7 = -w closeness max(e_toward . e_displacement, 0)`` from the sensing of step 5 (after
   the move).
7. *Observation* after the step, in the layout ``limits.obs_layout``: ``OBS_LAYOUTS`` maps each
   layout name to a function that builds one UAV's row from its position, velocity, destination
   and the sensing of step 5 (the names are those of ``jaxuam.layouts.OBS_LAYOUTS``; an
   unknown name raises ``ValueError``); the row length is the observation width. ABSENT UAV slots
   read zeros. The paper layout ``"paper"``: ``[(dest - pos) / position_scale,
   e_obstacle * closeness, e_ppz * closeness, vel / max_speed]``. The radar layout ``"radar"``
   (the rules in ``jaxuam.airspace.radar``'s docstring): own values, then the 8 nearest obstacles
   or UAVs and the 3 nearest PPZs in range, each relative to the UAV in its destination frame. The
   route layout ``"route"``: the radar's values, then the direct route's two waypoints (both the
   destination; a flight plan is written over them by whoever holds one). A new layout is one
   encoder function and its ``OBS_LAYOUTS`` entry here, next to its counterpart in ``sensing``.

Each rule is one function below (``step`` calls them in this order).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from jaxuam import registry

# Status codes (the same numbers as ``jaxuam.airspace.state``; a test checks they agree).
FLYING = 0
ARRIVED = 1
COLLIDED = 2
ENTERED_PPZ = 3
EXITED = 4
TIMED_OUT = 5
ABSENT = 6

EVENT_KEYS = (
    "arrived", "collided", "collided_static", "collided_dynamic", "collided_uav", "entered_ppz",
    "exited", "timed_out",
)
"""Per-UAV bool event flags of ``info``."""

_FLOAT_FIELDS = (
    "pos", "vel", "origin", "dest", "static_pos", "dyn_center", "dyn_axis", "dyn_half_path",
    "dyn_speed", "dyn_offset", "dyn_dir", "ppz_pos",
)
_BOOL_FIELDS = ("static_active", "dyn_active", "ppz_active")

State = dict[str, np.ndarray]
Controller = Callable[[State, np.ndarray, "PlainParams"], np.ndarray]


@dataclass(frozen=True)
class PlainParams:
    """The numbers the step needs, as Python floats / ints (float64), read once from ``EnvParams``."""

    dt: float
    max_steps: int
    max_accel: float
    max_speed: float
    arrival_radius: float
    obstacle_safety: float
    ppz_safety: float
    obstacle_range: float
    ppz_range: float
    position_scale: float
    radar_range: float
    area: float
    reward_kind: int
    r_arrive: float
    r_exit: float
    r_collide: float
    r_ppz: float
    dot_alpha: float
    dot_gamma: float
    dot_beta: float
    dot_threshold: float
    dist_alpha: float
    dist_beta: float
    progress_beta: float
    w_obstacle: float
    w_ppz: float


_PARAMS_CACHE: dict[tuple[int, float], tuple[Any, PlainParams]] = {}


def plain_params(params: Any, limits: Any) -> PlainParams:
    """Read the numbers of one (unbatched) ``EnvParams`` and ``EnvLimits`` into a ``PlainParams``.

    A ``PlainParams`` is passed through unchanged. Reading a jax scalar costs microseconds, so the
    result is remembered for the last few ``params`` objects (they are immutable pytrees).
    """
    if isinstance(params, PlainParams):
        return params
    key = (id(params), float(limits.area_m))
    hit = _PARAMS_CACHE.get(key)
    if hit is not None and hit[0] is params:
        return hit[1]
    ph, se, rw = params.physics, params.sensing, params.reward
    kind = int(rw.kind)
    if kind not in (0, 1, 2):
        raise ValueError(f"reward.kind must be 0 (dot, Eq. 7), 1 (distance, Eq. 6) or 2 (progress), "
                         f"got {kind}")
    plain = PlainParams(
        dt=float(ph.dt_s),
        max_steps=int(ph.max_steps),
        max_accel=float(ph.max_accel_mps2),
        max_speed=float(ph.max_speed_mps),
        arrival_radius=float(ph.arrival_radius_m),
        obstacle_safety=float(ph.obstacle_safety_m),
        ppz_safety=float(ph.ppz_safety_m),
        obstacle_range=float(se.obstacle_range_m),
        ppz_range=float(se.ppz_range_m),
        position_scale=float(se.position_scale_m),
        radar_range=float(se.radar_range_m),
        area=float(limits.area_m),
        reward_kind=kind,
        r_arrive=float(rw.r_arrive),
        r_exit=float(rw.r_exit),
        r_collide=float(rw.r_collide),
        r_ppz=float(rw.r_ppz),
        dot_alpha=float(rw.dot_alpha),
        dot_gamma=float(rw.dot_gamma),
        dot_beta=float(rw.dot_beta),
        dot_threshold=float(rw.dot_threshold),
        dist_alpha=float(rw.dist_alpha_per_m),
        dist_beta=float(rw.dist_beta),
        progress_beta=float(rw.progress_beta),
        w_obstacle=float(rw.w_obstacle),
        w_ppz=float(rw.w_ppz),
    )
    if len(_PARAMS_CACHE) > 16:
        _PARAMS_CACHE.clear()
    _PARAMS_CACHE[key] = (params, plain)
    return plain


def state_from_jax(state: Any) -> State:
    """Convert one unbatched ``AirspaceState`` into a dict of numpy arrays (float64, int64, bool).

    The dict has every field of the state, plus ``dyn_pos`` (D, 2): the dynamic-obstacle positions
    ``dyn_center + dyn_offset * dyn_axis`` in float64. ``dyn_pos`` is derived, for inspection only:
    ``step`` recomputes it from centre, axis and offset and writes the new one into its result.
    """
    out: State = {"time": np.asarray(state.time, dtype=np.int64).reshape(())}
    for name in _FLOAT_FIELDS:
        out[name] = np.array(getattr(state, name), dtype=np.float64)
    for name in _BOOL_FIELDS:
        out[name] = np.array(getattr(state, name), dtype=bool)
    out["status"] = np.array(state.status, dtype=np.int64)
    if out["pos"].ndim != 2:
        raise ValueError(f"state_from_jax takes one unbatched state; pos has shape {out['pos'].shape}")
    out["dyn_pos"] = _dyn_positions(out["dyn_center"], out["dyn_axis"], out["dyn_offset"])
    return out


# ----------------------------------------------------------------------------- small geometry


def _dyn_positions(center: np.ndarray, axis: np.ndarray, offset: np.ndarray) -> np.ndarray:
    out = np.zeros((len(offset), 2))
    for k in range(len(offset)):
        out[k, 0] = center[k, 0] + offset[k] * axis[k, 0]
        out[k, 1] = center[k, 1] + offset[k] * axis[k, 1]
    return out


def _dyn_velocities(axis: np.ndarray, direction: list, speed: np.ndarray,
                    p: PlainParams) -> list:
    """(vx, vy) of every dynamic obstacle: ``direction * speed * axis`` (m/s)."""
    del p
    return [(direction[k] * speed[k] * axis[k, 0], direction[k] * speed[k] * axis[k, 1])
            for k in range(len(direction))]


def _unit(x: float, y: float) -> tuple[float, float]:
    """(x, y) / |(x, y)|; the zero vector stays zero."""
    n = math.hypot(x, y)
    if n == 0.0:
        return 0.0, 0.0
    return x / n, y / n


def _closest_approach(r0x: float, r0y: float, r1x: float, r1y: float) -> float:
    """Smallest |r0 + t (r1 - r0)| over t in [0, 1] (separation at closest approach in a step)."""
    dx, dy = r1x - r0x, r1y - r0y
    dd = dx * dx + dy * dy
    t = 0.0
    if dd > 0.0:
        t = -(r0x * dx + r0y * dy) / dd
        t = min(max(t, 0.0), 1.0)
    return math.hypot(r0x + t * dx, r0y + t * dy)


def _closeness(dist: float, safety: float, range_m: float) -> float:
    if math.isinf(dist):
        return 0.0
    return min(max(1.0 - (dist - safety) / range_m, 0.0), 1.0)


# ----------------------------------------------------------------------------- the world, as lists


class _World(NamedTuple):
    """The entities a step does not move (static obstacles, PPZs, which dynamic ones are active)."""

    static_pos: list
    static_active: list
    dyn_active: list
    ppz_pos: list
    ppz_active: list


def _world(state: State) -> _World:
    return _World(
        state["static_pos"].tolist(), state["static_active"].tolist(),
        state["dyn_active"].tolist(), state["ppz_pos"].tolist(), state["ppz_active"].tolist(),
    )


class _DynStep(NamedTuple):
    """Rule 3 for every dynamic obstacle: where it starts, turns back and ends the step."""

    offset: list  # offset along the path after the step
    direction: list  # +-1 after the step
    pos0: list  # (x, y) at the start of the step
    pos_turn: list  # (x, y) where it first turned back (its end position if it did not)
    turn_frac: list  # fraction of the step at which it turned back (1.0 if it did not)
    pos1: list  # (x, y) at the end of the step


# ----------------------------------------------------------------------------- rules 1-3: motion


def _sanitise_actions(action: np.ndarray, n: int) -> tuple[list, list]:
    """Rule 1: (clean (ax, ay) per UAV, bad flag per UAV); non-finite -> (0, 0), else clip to [-1, 1]."""
    action = np.asarray(action, dtype=np.float64)
    if action.shape != (n, 2):
        raise ValueError(f"action must have shape ({n}, 2), got {action.shape}")
    clean, bad = [], []
    for i in range(n):
        ax, ay = float(action[i, 0]), float(action[i, 1])
        if not (math.isfinite(ax) and math.isfinite(ay)):
            clean.append((0.0, 0.0))
            bad.append(True)
        else:
            clean.append((min(max(ax, -1.0), 1.0), min(max(ay, -1.0), 1.0)))
            bad.append(False)
    return clean, bad


def _move_uavs(pos0: list, vel0: list, clean: list, flying0: list, p: PlainParams):
    """Rule 2: (positions, velocities) after the step; constant acceleration, speed capped."""
    pos1, vel1 = [], []
    for i in range(len(pos0)):
        x, y = pos0[i]
        vx, vy = vel0[i]
        if not flying0[i]:
            pos1.append([x, y])
            vel1.append([vx, vy])
            continue
        nvx = vx + clean[i][0] * p.max_accel * p.dt
        nvy = vy + clean[i][1] * p.max_accel * p.dt
        speed = math.hypot(nvx, nvy)
        if speed > p.max_speed:
            nvx *= p.max_speed / speed
            nvy *= p.max_speed / speed
        pos1.append([x + 0.5 * (vx + nvx) * p.dt, y + 0.5 * (vy + nvy) * p.dt])
        vel1.append([nvx, nvy])
    return pos1, vel1


def _bounce(off0: float, d0: float, speed: float, half: float, dt: float):
    """Rule 3 for one obstacle: (offset, direction, offset of its first turn-back, step fraction).

    Without a turn-back the third value is the end offset and the fourth 1.0.
    """
    off = off0 + d0 * speed * dt
    d = d0
    turned_at, turned_frac = None, 1.0
    while half > 0.0 and abs(off) > half:
        end = half if off > 0 else -half
        if turned_at is None:
            turned_at = end
            turned_frac = abs(end - off0) / (speed * dt)
        off = 2.0 * end - off  # as far back inside as it went past the end
        d = -d
    return off, d, (off if turned_at is None else turned_at), turned_frac


def _move_dynamic(state: State, p: PlainParams) -> _DynStep:
    """Rule 3: every dynamic obstacle back and forth along its path."""
    offset0 = state["dyn_offset"].tolist()
    direction0 = state["dyn_dir"].tolist()
    speeds = state["dyn_speed"].tolist()
    halves = state["dyn_half_path"].tolist()
    offset1, direction1, turn_offset, turn_frac = [], [], [], []
    for k in range(len(offset0)):
        off, d, turn, frac = _bounce(offset0[k], direction0[k], speeds[k], halves[k], p.dt)
        offset1.append(off)
        direction1.append(d)
        turn_offset.append(turn)
        turn_frac.append(frac)
    center, axis = state["dyn_center"], state["dyn_axis"]
    return _DynStep(
        offset=offset1,
        direction=direction1,
        pos0=_dyn_positions(center, axis, np.array(offset0)).tolist(),
        pos_turn=_dyn_positions(center, axis, np.array(turn_offset)).tolist(),
        turn_frac=turn_frac,
        pos1=_dyn_positions(center, axis, np.array(offset1)).tolist(),
    )


# ----------------------------------------------------------------------------- rule 4: events


def _swept_point_hit(x0, y0, x1, y1, points: list, active: list, safety: float) -> bool:
    """Rule 4: whether the move (x0, y0) -> (x1, y1) comes within ``safety`` of an active point."""
    for k in range(len(points)):
        if active[k]:
            qx, qy = points[k]
            if _closest_approach(qx - x0, qy - y0, qx - x1, qy - y1) < safety:
                return True
    return False


def _swept_dynamic_hit(x0, y0, x1, y1, dyn: _DynStep, active: list, safety: float) -> bool:
    """Rule 4: whether the move comes within ``safety`` of an active dynamic obstacle.

    An obstacle that turned back moves in two legs: start -> path end, path end -> end of step.
    """
    for k in range(len(dyn.pos0)):
        if active[k]:
            f = dyn.turn_frac[k]
            xm, ym = x0 + f * (x1 - x0), y0 + f * (y1 - y0)
            (ax, ay), (tx, ty), (bx, by) = dyn.pos0[k], dyn.pos_turn[k], dyn.pos1[k]
            ca1 = _closest_approach(ax - x0, ay - y0, tx - xm, ty - ym)
            ca2 = _closest_approach(tx - xm, ty - ym, bx - x1, by - y1)
            if min(ca1, ca2) < safety:
                return True
    return False


def _min_separation(i: int, pos0: list, pos1: list, flying0: list) -> float:
    """Rule 4: closest approach of UAV ``i`` to another UAV flying at the start (inf if none)."""
    (x0, y0), (x1, y1) = pos0[i], pos1[i]
    sep = math.inf
    for j in range(len(pos0)):
        if j != i and flying0[j]:
            sep = min(sep, _closest_approach(pos0[j][0] - x0, pos0[j][1] - y0,
                                             pos1[j][0] - x1, pos1[j][1] - y1))
    return sep


def _first_event(ev: dict, i: int, hits: tuple, in_ppz, outside, reached, out_of_time) -> int:
    """Rule 4: the new status of UAV ``i`` (first event of the list); sets its flags in ``ev``.

    ``hits`` is (static, dynamic, uav) collisions.
    """
    if any(hits):
        for key, hit in zip(("collided_static", "collided_dynamic", "collided_uav"), hits,
                            strict=True):
            ev[key][i] = hit
        ev["collided"][i] = True
        return COLLIDED
    for happened, key, code in ((in_ppz, "entered_ppz", ENTERED_PPZ), (outside, "exited", EXITED),
                                (reached, "arrived", ARRIVED), (out_of_time, "timed_out", TIMED_OUT)):
        if happened:
            ev[key][i] = True
            return code
    return FLYING


def _events(pos0, pos1, dest, status0, flying0, world: _World, dyn: _DynStep, time1: int,
            p: PlainParams):
    """Rule 4: swept events of the UAVs flying at the start of the step.

    Returns (statuses after the step, ``EVENT_KEYS`` -> per-UAV flags, min UAV separation).
    """
    n = len(pos0)
    ev = {key: [False] * n for key in EVENT_KEYS}
    min_sep = [math.inf] * n
    status1 = list(status0)
    for i in range(n):
        if not flying0[i]:
            continue
        (x0, y0), (x1, y1) = pos0[i], pos1[i]
        min_sep[i] = _min_separation(i, pos0, pos1, flying0)
        hits = (
            _swept_point_hit(x0, y0, x1, y1, world.static_pos, world.static_active,
                             p.obstacle_safety),
            _swept_dynamic_hit(x0, y0, x1, y1, dyn, world.dyn_active, p.obstacle_safety),
            min_sep[i] < p.obstacle_safety,
        )
        in_ppz = _swept_point_hit(x0, y0, x1, y1, world.ppz_pos, world.ppz_active, p.ppz_safety)
        outside = x1 < 0.0 or x1 > p.area or y1 < 0.0 or y1 > p.area
        reached = _closest_approach(dest[i][0] - x0, dest[i][1] - y0,
                                    dest[i][0] - x1, dest[i][1] - y1) < p.arrival_radius
        status1[i] = _first_event(ev, i, hits, in_ppz, outside, reached, time1 >= p.max_steps)
    return status1, ev, min_sep


# ----------------------------------------------------------------------------- rule 5: sensing


class Sensed(NamedTuple):
    """Rule 5 for one UAV: what its observation row and the reward are built from."""

    toward_obstacle: tuple[float, float]  # unit vector to the nearest obstacle or UAV (0 if none)
    obstacle_closeness: float  # in [0, 1]; 0 when none is in range
    toward_ppz: tuple[float, float]  # unit vector to the nearest active PPZ (0 if none)
    ppz_closeness: float
    nearest_obstacle_m: float  # distance to the nearest obstacle or UAV (inf if none)


def _nearest(x: float, y: float, points: list) -> tuple[float, float, float]:
    """(distance, dx, dy) from (x, y) to the nearest of ``points``; (inf, 0, 0) if there is none."""
    best, bx, by = math.inf, 0.0, 0.0
    for ex, ey in points:
        d = math.hypot(ex - x, ey - y)
        if d < best:
            best, bx, by = d, ex - x, ey - y
    return best, bx, by


def _sense(pos: list, status: list, world: _World, dyn_pos: list, p: PlainParams) -> list[Sensed]:
    """Rule 5: per UAV the nearest active static / dynamic obstacle or other flying UAV, and PPZ."""
    statics = [world.static_pos[k] for k in range(len(world.static_pos)) if world.static_active[k]]
    dyns = [dyn_pos[k] for k in range(len(dyn_pos)) if world.dyn_active[k]]
    ppzs = [world.ppz_pos[k] for k in range(len(world.ppz_pos)) if world.ppz_active[k]]
    out = []
    for i in range(len(pos)):
        x, y = pos[i]
        others = [pos[j] for j in range(len(pos)) if j != i and status[j] == FLYING]
        best, bx, by = _nearest(x, y, statics + dyns + others)
        best_p, px, py = _nearest(x, y, ppzs)
        c_obs = _closeness(best, p.obstacle_safety, p.obstacle_range)
        c_ppz = _closeness(best_p, p.ppz_safety, p.ppz_range)
        out.append(Sensed(_unit(bx, by), c_obs, _unit(px, py), c_ppz, best))
    return out


# ----------------------------------------------------------------------------- rule 6: reward


def _reward_one(x0, y0, x1, y1, dest: list, s: Sensed, ev: dict, i: int, p: PlainParams):
    """Rule 6 (Eq. 8) for one UAV flying at the start of the step: (reward, Eq. 7 dot product)."""
    mx, my = _unit(x1 - x0, y1 - y0)
    fx, fy = _unit(dest[0] - x0, dest[1] - y0)
    dot = fx * mx + fy * my
    if p.reward_kind == 0:  # Eq. 7
        if dot > p.dot_threshold:
            r_dest = p.dot_alpha * dot - p.dot_beta
        else:
            r_dest = p.dot_gamma * dot - p.dot_beta
    elif p.reward_kind == 1:  # Eq. 6
        dist = math.hypot(dest[0] - x1, dest[1] - y1)
        r_dest = p.dist_beta * math.exp(-p.dist_alpha * dist) - p.dist_beta
    else:  # progress: metres gained toward the destination per longest step
        gained = math.hypot(dest[0] - x0, dest[1] - y0) - math.hypot(dest[0] - x1, dest[1] - y1)
        r_dest = gained / (p.max_speed * p.dt) - p.progress_beta
    (ox, oy), (qx, qy) = s.toward_obstacle, s.toward_ppz
    r6 = -p.w_obstacle * s.obstacle_closeness * max(ox * mx + oy * my, 0.0)
    r7 = -p.w_ppz * s.ppz_closeness * max(qx * mx + qy * my, 0.0)
    r = r_dest + r6 + r7
    for key, value in (("arrived", p.r_arrive), ("exited", p.r_exit),
                       ("collided", p.r_collide), ("entered_ppz", p.r_ppz)):
        if ev[key][i]:
            r += value
    return r, dot


def _rewards(pos0, pos1, dest, flying0, ev: dict, sensed: list[Sensed], p: PlainParams):
    """Rule 6: (reward, Eq. 7 dot product) per UAV; 0 for UAVs not flying at the start."""
    n = len(pos0)
    reward, dest_dot = [0.0] * n, [0.0] * n
    for i in range(n):
        if flying0[i]:
            (x0, y0), (x1, y1) = pos0[i], pos1[i]
            reward[i], dest_dot[i] = _reward_one(x0, y0, x1, y1, dest[i], sensed[i], ev, i, p)
    return reward, dest_dot


# ----------------------------------------------------------------------------- rule 7: observation

class Scene(NamedTuple):
    """What rule 7 may read: the state after the step, as lists (``U`` UAVs, ``D`` dynamic)."""

    pos: list  # (x, y) per UAV
    vel: list
    dest: list
    status: list
    world: _World
    dyn_pos: list  # (x, y) per dynamic obstacle
    dyn_vel: list  # (vx, vy) per dynamic obstacle: direction * speed * axis


Encoder = Callable[[int, Scene, Sensed, PlainParams], list]
"""``encode(i, scene, sensed_i, p) -> row``: UAV ``i``'s observation values (Python floats)."""


def _encode_paper(i: int, scene: Scene, s: Sensed, p: PlainParams) -> list:
    """Rule 7, layout ``"paper"``: ``[d_f / scale, e_O c_O, e_PPZ c_PPZ, v / v_max]``."""
    (x, y), dest, vel = scene.pos[i], scene.dest[i], scene.vel[i]
    (e_ox, e_oy), co = s.toward_obstacle, s.obstacle_closeness
    (e_px, e_py), cp = s.toward_ppz, s.ppz_closeness
    return [
        (dest[0] - x) / p.position_scale, (dest[1] - y) / p.position_scale,
        e_ox * co, e_oy * co,
        e_px * cp, e_py * cp,
        vel[0] / p.max_speed, vel[1] / p.max_speed,
    ]


def _frame(x: float, y: float, dest: list) -> tuple[float, float]:
    """(cos, sin) of the direction from (x, y) to ``dest``; (1, 0) on the destination itself."""
    dx, dy = dest[0] - x, dest[1] - y
    n = math.hypot(dx, dy)
    if n <= 1e-6:
        return 1.0, 0.0
    return dx / n, dy / n


def _radar_own(i: int, scene: Scene, c: float, s: float, p: PlainParams) -> list:
    """Radar own values: destination distance, velocity, nearest border (all in UAV i's frame)."""
    (x, y), dest, (vx, vy) = scene.pos[i], scene.dest[i], scene.vel[i]
    borders = [(x, -1.0, 0.0), (p.area - x, 1.0, 0.0), (y, 0.0, -1.0), (p.area - y, 0.0, 1.0)]
    gap, bx, by = borders[0]
    for b in borders[1:]:
        if b[0] < gap:
            gap, bx, by = b
    close = min(max(1.0 - gap / p.obstacle_range, 0.0), 1.0)
    turn = lambda u, w: (c * u + s * w, -s * u + c * w)  # noqa: E731
    fvx, fvy = turn(vx / p.max_speed, vy / p.max_speed)
    ex, ey = turn(bx, by)
    return [math.hypot(dest[0] - x, dest[1] - y) / p.position_scale, fvx, fvy,
            ex * close, ey * close]


def _radar_obstacles(i: int, scene: Scene, c: float, s: float, k: int, p: PlainParams) -> list:
    """The ``k`` nearest obstacle slots of UAV i: 7 values each (``jaxuam.airspace.radar``)."""
    (x, y), (vx, vy) = scene.pos[i], scene.vel[i]
    w = scene.world
    ents = [(q, (0.0, 0.0), 0.0) for q, a in zip(w.static_pos, w.static_active, strict=True)
             if a]
    ents += [(q, v, 0.0) for q, v, a in zip(scene.dyn_pos, scene.dyn_vel, w.dyn_active,
                                                 strict=True) if a]
    ents += [(scene.pos[j], scene.vel[j], 1.0) for j in range(len(scene.pos))
             if j != i and scene.status[j] == FLYING]
    reach = p.radar_range + p.obstacle_safety
    seen = []
    for (ex, ey), (evx, evy), uav in ents:  # entity order: static, dynamic, UAVs (ties: first)
        d = math.hypot(ex - x, ey - y)
        if d <= reach:
            seen.append((d, ex - x, ey - y, evx - vx, evy - vy, uav))
    seen.sort(key=lambda t: t[0])  # a stable sort keeps the entity order among equal distances
    out = []
    for d, rx, ry, rvx, rvy, uav in seen[:k]:
        close = min(max(1.0 - (d - p.obstacle_safety) / p.radar_range, 0.0), 1.0)
        out += [(c * rx + s * ry) / reach, (-s * rx + c * ry) / reach,
                (c * rvx + s * rvy) / (2 * p.max_speed), (-s * rvx + c * rvy) / (2 * p.max_speed),
                close, uav, 1.0]
    return out + [0.0] * (7 * k - len(out))


def _radar_ppzs(i: int, scene: Scene, c: float, s: float, k: int, p: PlainParams) -> list:
    """The ``k`` nearest PPZ slots of UAV i: 4 values each (``jaxuam.airspace.radar``)."""
    x, y = scene.pos[i]
    reach = p.ppz_range + p.ppz_safety
    seen = []
    for (qx, qy), active in zip(scene.world.ppz_pos, scene.world.ppz_active, strict=True):
        d = math.hypot(qx - x, qy - y)
        if active and d <= reach:
            seen.append((d, qx - x, qy - y))
    seen.sort(key=lambda t: t[0])
    out = []
    for d, rx, ry in seen[:k]:
        close = min(max(1.0 - (d - p.ppz_safety) / p.ppz_range, 0.0), 1.0)
        out += [(c * rx + s * ry) / reach, (-s * rx + c * ry) / reach, close, 1.0]
    return out + [0.0] * (4 * k - len(out))


def radar_encoder(k_obstacles: int, k_ppz: int) -> Encoder:
    """Rule 7, a radar layout with ``k_obstacles`` and ``k_ppz`` slots (``jaxuam.airspace.radar``)."""

    def encode(i: int, scene: Scene, s: Sensed, p: PlainParams) -> list:
        del s
        c, sn = _frame(*scene.pos[i], scene.dest[i])
        return (_radar_own(i, scene, c, sn, p) + _radar_obstacles(i, scene, c, sn, k_obstacles, p)
                + _radar_ppzs(i, scene, c, sn, k_ppz, p))

    return encode


def route_encoder(k_obstacles: int, k_ppz: int) -> Encoder:
    """Rule 7, the route layout (``jaxuam.airspace.plan``).

    The radar's values, then the direct route's two waypoints, both the destination, relative,
    in UAV i's frame, / position scale.
    """
    radar = radar_encoder(k_obstacles, k_ppz)

    def encode(i: int, scene: Scene, s: Sensed, p: PlainParams) -> list:
        (x, y), dest = scene.pos[i], scene.dest[i]
        c, sn = _frame(x, y, dest)
        dx, dy = dest[0] - x, dest[1] - y
        wp = [(c * dx + sn * dy) / p.position_scale, (-sn * dx + c * dy) / p.position_scale]
        return radar(i, scene, s, p) + wp + wp

    return encode


OBS_LAYOUTS: dict[str, Encoder] = {}
"""Observation encoders by layout name: the same names as ``jaxuam.layouts.OBS_LAYOUTS``."""


def register_encoder(name: str, encode: Encoder) -> Encoder:
    """Rule 7: the plain encoder of the layout registered as ``name`` in ``jaxuam.layouts``."""
    return registry.add(OBS_LAYOUTS, name, encode, "layout encoder")


register_encoder("paper", _encode_paper)
register_encoder("radar", radar_encoder(8, 3))
register_encoder("route", route_encoder(8, 3))


def _encoder(limits: Any) -> Encoder:
    """Rule 7: the encoder of ``limits.obs_layout``; ``ValueError`` for a name not in ``OBS_LAYOUTS``."""
    return registry.find(OBS_LAYOUTS, limits.obs_layout, "obs_layout", sorted(OBS_LAYOUTS))


def _observation(scene: Scene, sensed: list[Sensed], encode: Encoder, p: PlainParams) -> np.ndarray:
    """Rule 7: (U, width) rows of ``encode``, width its row length; ABSENT UAV slots read zeros."""
    rows = []
    for i in range(len(scene.pos)):
        row = encode(i, scene, sensed[i], p)
        rows.append([0.0] * len(row) if scene.status[i] == ABSENT else row)
    width = len(rows[0]) if rows else 0
    return np.array(rows, dtype=np.float64).reshape(len(rows), width)


def observe(state: State, limits: Any, params: Any) -> np.ndarray:
    """(U, width) float64 observation of every UAV of ``state`` in the layout ``limits.obs_layout``."""
    encode = _encoder(limits)
    p = plain_params(params, limits)
    pos, status = state["pos"].tolist(), state["status"].tolist()
    dyn_pos = _dyn_positions(state["dyn_center"], state["dyn_axis"], state["dyn_offset"]).tolist()
    world = _world(state)
    sensed = _sense(pos, status, world, dyn_pos, p)
    dyn_vel = _dyn_velocities(state["dyn_axis"], state["dyn_dir"].tolist(), state["dyn_speed"], p)
    scene = Scene(pos, state["vel"].tolist(), state["dest"].tolist(), status, world, dyn_pos, dyn_vel)
    return _observation(scene, sensed, encode, p)


# ----------------------------------------------------------------------------- step


def _next_state(state: State, time1: int, pos1, vel1, status1, dyn: _DynStep) -> State:
    """A copy of ``state`` with what a step changes replaced."""
    n = len(pos1)
    new_state = {key: np.array(value, copy=True) for key, value in state.items()}
    new_state["time"] = np.asarray(time1, dtype=np.int64).reshape(())
    new_state["pos"] = np.array(pos1, dtype=np.float64).reshape(n, 2)
    new_state["vel"] = np.array(vel1, dtype=np.float64).reshape(n, 2)
    new_state["status"] = np.array(status1, dtype=np.int64)
    new_state["dyn_offset"] = np.array(dyn.offset, dtype=np.float64)
    new_state["dyn_dir"] = np.array(dyn.direction, dtype=np.float64)
    new_state["dyn_pos"] = np.array(dyn.pos1, dtype=np.float64).reshape(len(dyn.offset), 2)
    return new_state


def _info(ev: dict, flying0, bad, min_sep, sensed: list[Sensed], dest_dot, status1) -> dict:
    """The ``info`` dict of ``step`` (see there)."""
    info = {key: np.array(value, dtype=bool) for key, value in ev.items()}
    info["flying"] = np.array(flying0, dtype=bool)
    info["bad_action"] = np.array([b and f for b, f in zip(bad, flying0, strict=True)], dtype=bool)
    info["min_uav_separation_m"] = np.array(min_sep, dtype=np.float64)
    info["nearest_obstacle_m"] = np.array([s.nearest_obstacle_m for s in sensed], dtype=np.float64)
    info["dest_dot"] = np.array(dest_dot, dtype=np.float64)
    info["done"] = not any(s == FLYING for s in status1)
    return info


def step(state: State, action: np.ndarray, limits: Any, params: Any):
    """Advance one airspace by one step; the same meanings as ``AirspaceEnv.step``.

    Args:
        state: a dict from ``state_from_jax`` or from a previous ``step`` (not modified).
        action: (U, 2) actions in [-1, 1] (NaN / inf allowed: that UAV's action counts as zero).
        limits: the ``EnvLimits`` (only ``area_m`` and ``obs_layout`` are read).
        params: one unbatched ``EnvParams`` or a ``PlainParams``.

    Returns:
        ``(obs (U, width), new_state, reward (U,), terminated (U,), truncated (U,), info)``;
        ``info`` holds per UAV ``flying`` (flying at the start of the step), the event flags of
        ``EVENT_KEYS``, ``bad_action``, ``min_uav_separation_m``, ``nearest_obstacle_m``,
        ``dest_dot`` (the dot product of Eq. 7, for diagnostics) and the scalar ``done``.
    """
    encode = _encoder(limits)
    p = plain_params(params, limits)
    pos0, vel0, dest = state["pos"].tolist(), state["vel"].tolist(), state["dest"].tolist()
    status0 = state["status"].tolist()
    flying0 = [s == FLYING for s in status0]
    time1 = int(state["time"]) + 1
    world = _world(state)

    clean, bad = _sanitise_actions(action, len(status0))  # 1
    pos1, vel1 = _move_uavs(pos0, vel0, clean, flying0, p)  # 2
    dyn = _move_dynamic(state, p)  # 3
    status1, ev, min_sep = _events(pos0, pos1, dest, status0, flying0, world, dyn, time1, p)  # 4
    sensed = _sense(pos1, status1, world, dyn.pos1, p)  # 5
    reward, dest_dot = _rewards(pos0, pos1, dest, flying0, ev, sensed, p)  # 6
    dyn_vel = _dyn_velocities(state["dyn_axis"], dyn.direction, state["dyn_speed"], p)
    obs = _observation(Scene(pos1, vel1, dest, status1, world, dyn.pos1, dyn_vel), sensed, encode,
                       p)  # 7

    info = _info(ev, flying0, bad, min_sep, sensed, dest_dot, status1)
    terminated = [ev["collided"][i] or ev["entered_ppz"][i] or ev["exited"][i] or ev["arrived"][i]
                  for i in range(len(status0))]
    return (obs, _next_state(state, time1, pos1, vel1, status1, dyn),
            np.array(reward, dtype=np.float64), np.array(terminated, dtype=bool),
            info["timed_out"].copy(), info)


# ----------------------------------------------------------------------------- controllers, rollout


def straight(state: State, obs: np.ndarray, params: Any) -> np.ndarray:
    """Plain version of ``jaxuam.control.straight.straight``: fly at the destination, brake to arrive.

    Tracks ``e_F * min(v_max, sqrt(2 * 0.7 * max_accel * D))``. ``params`` is an ``EnvParams``
    or a ``PlainParams`` (limits are not needed).
    """
    del obs
    if isinstance(params, PlainParams):
        max_speed, max_accel, dt = params.max_speed, params.max_accel, params.dt
    else:
        ph = params.physics
        max_speed, max_accel, dt = float(ph.max_speed_mps), float(ph.max_accel_mps2), float(ph.dt_s)
    n = len(state["status"])
    out = np.zeros((n, 2))
    for i in range(n):
        dx = state["dest"][i, 0] - state["pos"][i, 0]
        dy = state["dest"][i, 1] - state["pos"][i, 1]
        dist = math.hypot(dx, dy)
        speed = min(max_speed, math.sqrt(2.0 * 0.7 * max_accel * dist))
        ex, ey = _unit(dx, dy)
        for c, e in ((0, ex), (1, ey)):
            want = (e * speed - state["vel"][i, c]) / (max_accel * dt)
            out[i, c] = min(max(want, -1.0), 1.0)
    return out


def rollout(state: State, controller: Controller, n_steps: int, limits: Any, params: Any,
            *, stop_when_done: bool = True) -> tuple[State, dict[str, np.ndarray]]:
    """Run one airspace for up to ``n_steps`` steps under ``controller``.

    ``controller(state, obs, plain_params) -> (U, 2)`` actions. With ``stop_when_done`` the loop
    stops after the step in which the last UAV ended. Returns the final state and the trajectory:
    ``reward``, ``terminated``, ``truncated``, ``status``, ``pos`` and ``obs`` stacked over the
    steps taken (leading axis T), plus ``steps`` (T).
    """
    p = plain_params(params, limits)
    obs = observe(state, limits, p)
    keys = ("reward", "terminated", "truncated", "status", "pos", "obs")
    traj: dict[str, list] = {k: [] for k in keys}
    for _ in range(n_steps):
        action = controller(state, obs, p)
        obs, state, reward, terminated, truncated, info = step(state, action, limits, p)
        traj["reward"].append(reward)
        traj["terminated"].append(terminated)
        traj["truncated"].append(truncated)
        traj["status"].append(state["status"])
        traj["pos"].append(state["pos"])
        traj["obs"].append(obs)
        if stop_when_done and info["done"]:
            break
    n = len(state["status"])
    shapes = {"reward": (n,), "terminated": (n,), "truncated": (n,), "status": (n,), "pos": (n, 2),
              "obs": obs.shape}
    out = {k: (np.stack(v) if v else np.zeros((0, *shapes[k]))) for k, v in traj.items()}
    out["steps"] = np.asarray(len(traj["reward"]))
    return state, out
