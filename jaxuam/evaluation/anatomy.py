"""Collision anatomy: every UAV-UAV collision and loss of separation of recorded flights, described.

Reads recorded episodes (``evaluation.trajectory``: positions, velocities, accelerations and
statuses at every step) with numpy, after the flights; nothing here runs under ``jit``.

An **event** is a pair of UAVs (i, j) and a step:

* a UAV-UAV **collision**: both end ``COLLIDED`` in the same step and their closest approach
  during it is under the 50 m safety distance (a UAV that hit an obstacle has no such partner);
* a **loss of separation** (LoS): the two are closer than ``LOS_SEPARATION_M`` after a step and
  were not after the one before (the onset of a LoS pair-event, counted as
  ``evaluation.separation`` counts them).

Each event is described at the last state before it (``t - 1``; ``t`` is the step it happened
in): the **encounter** (the angle between the two velocities when the first of the two saw the
other in its radar: ``head-on`` above ``HEAD_ON_DEG``, ``overtaking`` below ``OVERTAKING_DEG``,
``crossing`` between), the closing speed, how long each had the other in its radar, how many
entities were within the radar's range, how far each was from its destination, and what each
did in the ``ACTION_WINDOW_S`` before: mean acceleration (a share of the maximum) and its mean
component away from the other UAV (positive: steering away).

**In the radar** follows ``airspace.radar``'s rule: the other UAV's 50 m zone is within
``radar_range_m`` and it is among the ``k_obstacles`` nearest of every obstacle and flying UAV
(by gap to the zone's edge); ties are not broken by index here, which can differ from the radar
by one slot in a tie.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from jaxuam.airspace.state import COLLIDED, FLYING
from jaxuam.config import LOS_SEPARATION_M

HEAD_ON_DEG = 135.0
"""Velocities more than this far apart at first sight: a head-on encounter (degrees)."""

OVERTAKING_DEG = 45.0
"""Velocities less than this far apart at first sight: an overtaking encounter (degrees)."""

ENCOUNTERS = ("head-on", "crossing", "overtaking")
"""The encounter kinds, by angle between the two velocities at first sight."""

ACTION_WINDOW_S = 10.0
"""The seconds before an event whose actions are summarised."""

NEAR_DESTINATION_M = 1000.0
"""An event with a UAV this close to its destination counts as near a destination (metres)."""

STILL_MPS = 1.0
"""A UAV slower than this has no heading of its own; its destination's direction stands in."""


@dataclass(frozen=True)
class Sensor:
    """The radar's reach: its range (m), obstacle slots, and the obstacle safety distance (m)."""

    range_m: float
    slots: int
    safety_m: float


@dataclass(frozen=True)
class Event:
    """One collision or loss of separation between UAVs ``i`` and ``j`` at step ``t``.

    Times in seconds, distances in metres, speeds in m/s; ``seen_*_s`` is how long UAV i (j)
    had the other in its radar without a break up to ``t - 1`` (0: not in its radar then);
    ``speed_mps`` the two UAVs' mean speed at ``t - 1``; ``accel_*`` and ``away_*`` are in units
    of the maximum acceleration per axis (0.3 g; a corner action reads up to 1.41), means over
    the window before.
    """

    kind: str
    episode: int
    i: int
    j: int
    t: int
    encounter: str
    angle_deg: float
    closing_mps: float
    seen_i_s: float
    seen_j_s: float
    in_range: float
    dest_near_m: float
    dest_far_m: float
    speed_mps: float
    accel_i: float
    accel_j: float
    away_i: float
    away_j: float

    def row(self) -> dict:
        """The event as a flat dict (one CSV row)."""
        return asdict(self)


def _pair_closest_sq(p0: np.ndarray, p1: np.ndarray, i: int) -> np.ndarray:
    """(U,) squared closest approach of UAV ``i`` to every UAV over one straight step."""
    r0, r1 = p0 - p0[i], p1 - p1[i]
    d = r1 - r0
    dd = np.sum(d * d, axis=-1)
    s = np.clip(-np.sum(r0 * d, axis=-1) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    closest = r0 + s[:, None] * d
    return np.sum(closest * closest, axis=-1)


def uav_collisions(traj: dict, safety_m: float) -> list[tuple[int, int, int]]:
    """``(i, j, t)`` of every UAV-UAV collision of one episode, ``i < j``, once per pair."""
    status, pos = traj["status"], traj["pos"]
    found = set()
    for t in range(1, status.shape[0]):
        hit = np.flatnonzero((status[t] == COLLIDED) & (status[t - 1] == FLYING))
        for i in hit:
            sq = _pair_closest_sq(pos[t - 1], pos[t], i)
            sq[i] = np.inf
            sq[status[t - 1] != FLYING] = np.inf
            j = int(np.argmin(sq))
            if sq[j] < safety_m * safety_m and status[t, j] == COLLIDED:
                found.add((min(i, j), max(i, j), t))
    return sorted(found, key=lambda e: (e[2], e[0], e[1]))


def los_onsets(traj: dict) -> list[tuple[int, int, int]]:
    """``(i, j, t)`` where a pair of flying UAVs comes within ``LOS_SEPARATION_M``, ``i < j``."""
    status, pos = traj["status"], traj["pos"]
    n = pos.shape[1]
    upper = np.triu(np.ones((n, n), bool), 1)
    before = np.zeros((n, n), bool)
    out = []
    for t in range(status.shape[0]):
        flying = status[t] == FLYING
        if t > 0:  # a pair that ends in this step is still counted at the step it closed in
            flying = flying | ((status[t - 1] == FLYING) & (status[t] != FLYING))
        d = np.linalg.norm(pos[t][:, None] - pos[t][None], axis=-1)
        now = (d < LOS_SEPARATION_M) & flying[:, None] & flying[None] & upper
        out += [(int(i), int(j), t) for i, j in zip(*np.nonzero(now & ~before), strict=True)]
        before = now
    return out


def _gaps(traj: dict, t: int, i: int, sensor: Sensor) -> tuple[np.ndarray, np.ndarray]:
    """Gaps (m) from UAV i at step t to every obstacle, and to every UAV (inf if not flying)."""
    here = traj["pos"][t, i]
    static = np.where(traj["static_active"],
                      np.linalg.norm(traj["static_pos"] - here, axis=-1) - traj["static_radius_m"],
                      np.inf)
    dyn = np.where(traj["dyn_active"],
                   np.linalg.norm(traj["dyn_pos"][t] - here, axis=-1) - sensor.safety_m, np.inf)
    uav = np.linalg.norm(traj["pos"][t] - here, axis=-1) - sensor.safety_m
    uav = np.where(traj["status"][t] == FLYING, uav, np.inf)
    uav[i] = np.inf
    return np.concatenate([static, dyn]), uav


def in_radar(traj: dict, t: int, i: int, j: int, sensor: Sensor) -> bool:
    """Whether UAV j is in UAV i's radar at step t (within range and among the nearest slots)."""
    fixed, uav = _gaps(traj, t, i, sensor)
    gap = uav[j]
    if not gap <= sensor.range_m:
        return False
    nearer = np.sum(fixed < gap) + np.sum(uav < gap)
    return bool(nearer < sensor.slots)


def seen_since(traj: dict, t: int, i: int, j: int, sensor: Sensor) -> int | None:
    """The first step of the unbroken run, ending at ``t``, in which i had j in its radar."""
    if not in_radar(traj, t, i, j, sensor):
        return None
    s = t
    while s > 0 and traj["status"][s - 1, j] == FLYING and in_radar(traj, s - 1, i, j, sensor):
        s -= 1
    return s


def _heading(traj: dict, t: int, i: int) -> np.ndarray:
    """UAV i's velocity at step t, or its destination's direction when it is nearly still."""
    v = traj["vel"][t, i]
    if np.linalg.norm(v) >= STILL_MPS:
        return v
    return traj["dest"][i] - traj["pos"][t, i]


def encounter_of(angle_deg: float) -> str:
    """``head-on``, ``crossing`` or ``overtaking`` by the angle between the velocities."""
    if angle_deg > HEAD_ON_DEG:
        return "head-on"
    return "overtaking" if angle_deg < OVERTAKING_DEG else "crossing"


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    cos = np.dot(a, b) / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-9)
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def _actions(traj: dict, t: int, i: int, j: int, window: int, a_max: float) -> tuple[float, float]:
    """Mean |acceleration| and its mean component away from j over steps ``t - window .. t - 1``."""
    lo = max(t - window, 0)
    acc = traj["accel_mps2"][lo:t, i]
    if acc.shape[0] == 0:
        return 0.0, 0.0
    away = traj["pos"][lo:t, i] - traj["pos"][lo:t, j]
    away = away / np.maximum(np.linalg.norm(away, axis=-1, keepdims=True), 1e-9)
    size = float(np.mean(np.linalg.norm(acc, axis=-1)) / a_max)
    return size, float(np.mean(np.sum(acc * away, axis=-1)) / a_max)


def describe(traj: dict, kind: str, episode: int, i: int, j: int, t: int, sensor: Sensor,
             a_max: float) -> Event:
    """The ``Event`` of pair (i, j) at step ``t`` of one recorded episode (see the module)."""
    dt = float(traj["dt_s"])
    last = max(t - 1, 0)
    s_i, s_j = seen_since(traj, last, i, j, sensor), seen_since(traj, last, j, i, sensor)
    first = min(s for s in (s_i, s_j, last) if s is not None)
    angle = _angle_deg(_heading(traj, first, i), _heading(traj, first, j))
    rel = traj["pos"][last, j] - traj["pos"][last, i]
    rel_v = traj["vel"][last, j] - traj["vel"][last, i]
    closing = -float(np.dot(rel, rel_v) / max(np.linalg.norm(rel), 1e-9))
    in_range = np.mean([np.sum(np.concatenate(_gaps(traj, last, u, sensor)) <= sensor.range_m)
                        for u in (i, j)])
    to_dest = np.linalg.norm(traj["dest"][[i, j]] - traj["pos"][last, [i, j]], axis=-1)
    speed = float(np.mean(np.linalg.norm(traj["vel"][last, [i, j]], axis=-1)))
    window = int(round(ACTION_WINDOW_S / dt))
    acc_i, away_i = _actions(traj, t, i, j, window, a_max)
    acc_j, away_j = _actions(traj, t, j, i, window, a_max)
    seen = lambda s: 0.0 if s is None else (last - s) * dt  # noqa: E731
    return Event(kind, episode, i, j, t, encounter_of(angle), angle, closing, seen(s_i),
                 seen(s_j), float(in_range), float(np.min(to_dest)), float(np.max(to_dest)),
                 speed, acc_i, acc_j, away_i, away_j)


def episode_events(traj: dict, episode: int, sensor: Sensor, a_max: float) -> list[Event]:
    """Every UAV-UAV collision and LoS onset of one recorded episode, described."""
    found = [("collision", e) for e in uav_collisions(traj, sensor.safety_m)]
    found += [("los", e) for e in los_onsets(traj)]
    return [describe(traj, kind, episode, i, j, t, sensor, a_max) for kind, (i, j, t) in found]


def summary(events: list[Event], flights: int) -> dict:
    """Counts per 1000 flights and the shares and medians of each kind of event.

    Per kind (``collision``, ``los``): ``per_1000_flights``; the share of each encounter;
    medians of the closing speed, of the shorter and longer radar time, of the entities in
    range; the share near a destination (``NEAR_DESTINATION_M``) and the share in which the
    pair had had each other in view for less than ``ACTION_WINDOW_S``; the mean acceleration
    and steering away over the window (both UAVs).
    """
    return {kind: _summarise([e for e in events if e.kind == kind], flights)
            for kind in ("collision", "los")}


def _summarise(ev: list[Event], flights: int) -> dict:
    """``summary`` of the events of one kind."""
    k = max(len(ev), 1)

    def col(f) -> np.ndarray:
        return np.array([f(e) for e in ev], float)

    shorter = col(lambda e: min(e.seen_i_s, e.seen_j_s))
    share = lambda mask: float(np.mean(mask)) if ev else float("nan")  # noqa: E731
    return {
        "count": len(ev),
        "per_1000_flights": 1000.0 * len(ev) / max(flights, 1),
        **{f"share_{name}": sum(e.encounter == name for e in ev) / k for name in ENCOUNTERS},
        "median_closing_mps": _median(col(lambda e: e.closing_mps)),
        "median_speed_mps": _median(col(lambda e: e.speed_mps)),
        "median_seen_shorter_s": _median(shorter),
        "median_seen_longer_s": _median(col(lambda e: max(e.seen_i_s, e.seen_j_s))),
        "share_seen_late": share(shorter < ACTION_WINDOW_S),
        "median_in_range": _median(col(lambda e: e.in_range)),
        "share_near_destination": share(col(lambda e: e.dest_near_m) < NEAR_DESTINATION_M),
        "mean_accel": _mean(np.concatenate([col(lambda e: e.accel_i), col(lambda e: e.accel_j)])),
        "mean_away": _mean(np.concatenate([col(lambda e: e.away_i), col(lambda e: e.away_j)])),
    }


def _median(x: np.ndarray) -> float:
    return float(np.median(x)) if x.size else float("nan")


def _mean(x: np.ndarray) -> float:
    return float(np.mean(x)) if x.size else float("nan")
