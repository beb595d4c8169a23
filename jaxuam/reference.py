"""A second, deliberately plain implementation of the airspace step: numpy / Python floats, loops.

This module re-implements the rules of ``jaxuam.airspace`` (the module docstrings of
``dynamics``, ``events``, ``sensing``, ``reward`` and ``env`` state them) the way a researcher
would write them first: one airspace at a time, float64 (Python floats), explicit ``for`` loops
over UAVs and entities, plain ``math``. It does not call any ``jaxuam.airspace`` function and it
does not import jax; the only thing it reads from the JAX side is the numbers of an ``EnvParams``
(and ``EnvLimits.area_m``). Two uses:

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
   step and the unit displacement) or Eq. 6 (distance to the destination after the step) by
   ``reward.kind``, and ``R6 / R7 = -w closeness max(e_toward . e_displacement, 0)`` from the sensing of
   step 5 (after the move).
7. *Observation*: per UAV ``[(dest - pos) / position_scale, e_obstacle * closeness,
   e_ppz * closeness, vel / max_speed]`` after the step; ABSENT UAV slots read zeros.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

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
    if kind not in (0, 1):
        raise ValueError(f"reward.kind must be 0 (dot, Eq. 7) or 1 (distance, Eq. 6), got {kind}")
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


# ----------------------------------------------------------------------------- sensing


def _sense(pos, vel, dest, status, static_pos, static_active, dyn_pos, dyn_active, ppz_pos,
           ppz_active, p: PlainParams):
    """Sensing of every UAV (lists in, lists out): obs rows, toward/closeness of obstacle and PPZ."""
    n = len(pos)
    obs, toward_obs, c_obs, toward_ppz, c_ppz, nearest = [], [], [], [], [], []
    for i in range(n):
        x, y = pos[i]
        # Every entity a UAV keeps 50 m from: active static, active dynamic, other flying UAVs.
        candidates = []
        for k in range(len(static_pos)):
            if static_active[k]:
                candidates.append(static_pos[k])
        for k in range(len(dyn_pos)):
            if dyn_active[k]:
                candidates.append(dyn_pos[k])
        for j in range(n):
            if j != i and status[j] == FLYING:
                candidates.append(pos[j])
        best, bx, by = math.inf, 0.0, 0.0
        for ex, ey in candidates:
            d = math.hypot(ex - x, ey - y)
            if d < best:
                best, bx, by = d, ex - x, ey - y
        e_ox, e_oy = _unit(bx, by)
        co = _closeness(best, p.obstacle_safety, p.obstacle_range)

        best_p, px, py = math.inf, 0.0, 0.0
        for k in range(len(ppz_pos)):
            if ppz_active[k]:
                d = math.hypot(ppz_pos[k][0] - x, ppz_pos[k][1] - y)
                if d < best_p:
                    best_p, px, py = d, ppz_pos[k][0] - x, ppz_pos[k][1] - y
        e_px, e_py = _unit(px, py)
        cp = _closeness(best_p, p.ppz_safety, p.ppz_range)

        if status[i] == ABSENT:
            row = [0.0] * 8
        else:
            row = [
                (dest[i][0] - x) / p.position_scale, (dest[i][1] - y) / p.position_scale,
                e_ox * co, e_oy * co,
                e_px * cp, e_py * cp,
                vel[i][0] / p.max_speed, vel[i][1] / p.max_speed,
            ]
        obs.append(row)
        toward_obs.append((e_ox, e_oy))
        c_obs.append(co)
        toward_ppz.append((e_px, e_py))
        c_ppz.append(cp)
        nearest.append(best)
    return obs, toward_obs, c_obs, toward_ppz, c_ppz, nearest


def _sense_state(state: State, p: PlainParams):
    dyn_pos = _dyn_positions(state["dyn_center"], state["dyn_axis"], state["dyn_offset"])
    return _sense(
        state["pos"].tolist(), state["vel"].tolist(), state["dest"].tolist(),
        state["status"].tolist(), state["static_pos"].tolist(), state["static_active"].tolist(),
        dyn_pos.tolist(), state["dyn_active"].tolist(), state["ppz_pos"].tolist(),
        state["ppz_active"].tolist(), p,
    )


def observe(state: State, limits: Any, params: Any) -> np.ndarray:
    """(U, 8) float64 observation of every UAV of ``state`` (layout in the module docstring)."""
    p = plain_params(params, limits)
    obs = _sense_state(state, p)[0]
    return np.array(obs, dtype=np.float64).reshape(len(state["status"]), 8)


# ----------------------------------------------------------------------------- step


def step(state: State, action: np.ndarray, limits: Any, params: Any):
    """Advance one airspace by one step; the same meanings as ``AirspaceEnv.step``.

    Args:
        state: a dict from ``state_from_jax`` or from a previous ``step`` (not modified).
        action: (U, 2) actions in [-1, 1] (NaN / inf allowed: that UAV's action counts as zero).
        limits: the ``EnvLimits`` (only ``area_m`` is read).
        params: one unbatched ``EnvParams`` or a ``PlainParams``.

    Returns:
        ``(obs (U, 8), new_state, reward (U,), terminated (U,), truncated (U,), info)``; ``info``
        holds per UAV ``flying`` (flying at the start of the step), the event flags of
        ``EVENT_KEYS``, ``bad_action``, ``min_uav_separation_m``, ``nearest_obstacle_m``,
        ``dest_dot`` (the dot product of Eq. 7, for diagnostics) and the scalar ``done``.
    """
    p = plain_params(params, limits)
    action = np.asarray(action, dtype=np.float64)
    n = len(state["status"])
    if action.shape != (n, 2):
        raise ValueError(f"action must have shape ({n}, 2), got {action.shape}")

    pos0 = state["pos"].tolist()
    vel0 = state["vel"].tolist()
    dest = state["dest"].tolist()
    status0 = state["status"].tolist()
    flying0 = [s == FLYING for s in status0]
    time1 = int(state["time"]) + 1

    # 1. Sanitise actions.
    clean, bad = [], []
    for i in range(n):
        ax, ay = float(action[i, 0]), float(action[i, 1])
        if not (math.isfinite(ax) and math.isfinite(ay)):
            clean.append((0.0, 0.0))
            bad.append(True)
        else:
            clean.append((min(max(ax, -1.0), 1.0), min(max(ay, -1.0), 1.0)))
            bad.append(False)

    # 2. UAV kinematics: constant acceleration over the step, speed capped, trapezoidal position.
    pos1, vel1 = [], []
    for i in range(n):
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

    # 3. Dynamic obstacles: back and forth along their paths.
    offset0 = state["dyn_offset"].tolist()
    direction0 = state["dyn_dir"].tolist()
    speeds = state["dyn_speed"].tolist()
    halves = state["dyn_half_path"].tolist()
    offset1, direction1 = [], []
    turn_offset, turn_frac = [], []  # where and when in the step it first turned back
    for k in range(len(offset0)):
        off = offset0[k] + direction0[k] * speeds[k] * p.dt
        d = direction0[k]
        turned_at, turned_frac = None, 1.0
        while halves[k] > 0.0 and abs(off) > halves[k]:
            end = halves[k] if off > 0 else -halves[k]
            if turned_at is None:
                turned_at = end
                turned_frac = abs(end - offset0[k]) / (speeds[k] * p.dt)
            off = 2.0 * end - off  # as far back inside as it went past the end
            d = -d
        offset1.append(off)
        direction1.append(d)
        turn_offset.append(off if turned_at is None else turned_at)
        turn_frac.append(turned_frac)
    dyn_center = state["dyn_center"]
    dyn_axis = state["dyn_axis"]
    dyn_pos0 = _dyn_positions(dyn_center, dyn_axis, np.array(offset0)).tolist()
    dyn_pos1 = _dyn_positions(dyn_center, dyn_axis, np.array(offset1)).tolist()
    dyn_turn = _dyn_positions(dyn_center, dyn_axis, np.array(turn_offset)).tolist()

    # 4. Events, swept over the step, for UAVs flying at its start; the first in the list wins.
    static_pos = state["static_pos"].tolist()
    static_active = state["static_active"].tolist()
    dyn_active = state["dyn_active"].tolist()
    ppz_pos = state["ppz_pos"].tolist()
    ppz_active = state["ppz_active"].tolist()
    ev = {key: [False] * n for key in EVENT_KEYS}
    min_sep = [math.inf] * n
    status1 = list(status0)
    for i in range(n):
        if not flying0[i]:
            continue
        (x0, y0), (x1, y1) = pos0[i], pos1[i]
        hit_static = False
        for k in range(len(static_pos)):
            if static_active[k]:
                sx, sy = static_pos[k]
                if _closest_approach(sx - x0, sy - y0, sx - x1, sy - y1) < p.obstacle_safety:
                    hit_static = True
        hit_dyn = False
        for k in range(len(dyn_pos0)):
            if dyn_active[k]:
                # Two legs if it turned back: start -> path end, path end -> end of step.
                f = turn_frac[k]
                xm, ym = x0 + f * (x1 - x0), y0 + f * (y1 - y0)
                ca1 = _closest_approach(dyn_pos0[k][0] - x0, dyn_pos0[k][1] - y0,
                                        dyn_turn[k][0] - xm, dyn_turn[k][1] - ym)
                ca2 = _closest_approach(dyn_turn[k][0] - xm, dyn_turn[k][1] - ym,
                                        dyn_pos1[k][0] - x1, dyn_pos1[k][1] - y1)
                if min(ca1, ca2) < p.obstacle_safety:
                    hit_dyn = True
        for j in range(n):
            if j != i and flying0[j]:
                sep = _closest_approach(pos0[j][0] - x0, pos0[j][1] - y0,
                                        pos1[j][0] - x1, pos1[j][1] - y1)
                min_sep[i] = min(min_sep[i], sep)
        hit_uav = min_sep[i] < p.obstacle_safety
        in_ppz = False
        for k in range(len(ppz_pos)):
            if ppz_active[k]:
                qx, qy = ppz_pos[k]
                if _closest_approach(qx - x0, qy - y0, qx - x1, qy - y1) < p.ppz_safety:
                    in_ppz = True
        outside = x1 < 0.0 or x1 > p.area or y1 < 0.0 or y1 > p.area
        reached = _closest_approach(dest[i][0] - x0, dest[i][1] - y0,
                                    dest[i][0] - x1, dest[i][1] - y1) < p.arrival_radius
        if hit_static or hit_dyn or hit_uav:
            status1[i] = COLLIDED
            ev["collided"][i] = True
            ev["collided_static"][i] = hit_static
            ev["collided_dynamic"][i] = hit_dyn
            ev["collided_uav"][i] = hit_uav
        elif in_ppz:
            status1[i] = ENTERED_PPZ
            ev["entered_ppz"][i] = True
        elif outside:
            status1[i] = EXITED
            ev["exited"][i] = True
        elif reached:
            status1[i] = ARRIVED
            ev["arrived"][i] = True
        elif time1 >= p.max_steps:
            status1[i] = TIMED_OUT
            ev["timed_out"][i] = True

    # 5. Sensing of the state after the step.
    obs, toward_obs, c_obs, toward_ppz, c_ppz, nearest = _sense(
        pos1, vel1, dest, status1, static_pos, static_active, dyn_pos1, dyn_active, ppz_pos,
        ppz_active, p,
    )

    # 6. Reward, Eq. 8.
    reward = [0.0] * n
    dest_dot = [0.0] * n
    for i in range(n):
        if not flying0[i]:
            continue
        (x0, y0), (x1, y1) = pos0[i], pos1[i]
        mx, my = _unit(x1 - x0, y1 - y0)
        fx, fy = _unit(dest[i][0] - x0, dest[i][1] - y0)
        dot = fx * mx + fy * my
        dest_dot[i] = dot
        if p.reward_kind == 0:  # Eq. 7
            if dot > p.dot_threshold:
                r_dest = p.dot_alpha * dot - p.dot_beta
            else:
                r_dest = p.dot_gamma * dot - p.dot_beta
        else:  # Eq. 6
            dist = math.hypot(dest[i][0] - x1, dest[i][1] - y1)
            r_dest = p.dist_beta * math.exp(-p.dist_alpha * dist) - p.dist_beta
        r6 = -p.w_obstacle * c_obs[i] * max(toward_obs[i][0] * mx + toward_obs[i][1] * my, 0.0)
        r7 = -p.w_ppz * c_ppz[i] * max(toward_ppz[i][0] * mx + toward_ppz[i][1] * my, 0.0)
        r = r_dest + r6 + r7
        if ev["arrived"][i]:
            r += p.r_arrive
        if ev["exited"][i]:
            r += p.r_exit
        if ev["collided"][i]:
            r += p.r_collide
        if ev["entered_ppz"][i]:
            r += p.r_ppz
        reward[i] = r

    new_state = {key: np.array(value, copy=True) for key, value in state.items()}
    new_state["time"] = np.asarray(time1, dtype=np.int64).reshape(())
    new_state["pos"] = np.array(pos1, dtype=np.float64).reshape(n, 2)
    new_state["vel"] = np.array(vel1, dtype=np.float64).reshape(n, 2)
    new_state["status"] = np.array(status1, dtype=np.int64)
    new_state["dyn_offset"] = np.array(offset1, dtype=np.float64)
    new_state["dyn_dir"] = np.array(direction1, dtype=np.float64)
    new_state["dyn_pos"] = np.array(dyn_pos1, dtype=np.float64).reshape(len(offset1), 2)

    terminated = [
        ev["collided"][i] or ev["entered_ppz"][i] or ev["exited"][i] or ev["arrived"][i]
        for i in range(n)
    ]
    info = {key: np.array(value, dtype=bool) for key, value in ev.items()}
    info["flying"] = np.array(flying0, dtype=bool)
    info["bad_action"] = np.array([bad[i] and flying0[i] for i in range(n)], dtype=bool)
    info["min_uav_separation_m"] = np.array(min_sep, dtype=np.float64)
    info["nearest_obstacle_m"] = np.array(nearest, dtype=np.float64)
    info["dest_dot"] = np.array(dest_dot, dtype=np.float64)
    info["done"] = not any(s == FLYING for s in status1)
    return (
        np.array(obs, dtype=np.float64).reshape(n, 8),
        new_state,
        np.array(reward, dtype=np.float64),
        np.array(terminated, dtype=bool),
        info["timed_out"].copy(),
        info,
    )


# ----------------------------------------------------------------------------- controllers, rollout


def straight(state: State, obs: np.ndarray, params: Any) -> np.ndarray:
    """Plain version of ``jaxuam.control.straight``: fly at the destination, brake to arrive.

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
              "obs": (n, 8)}
    out = {k: (np.stack(v) if v else np.zeros((0, *shapes[k]))) for k, v in traj.items()}
    out["steps"] = np.asarray(len(traj["reward"]))
    return state, out
