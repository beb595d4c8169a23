"""From a demand sweep's flights to per-cell rows and the capacity in flights per hour.

A cell's flights are its **measured flights** (due in the window, ``evaluation.demand``); every
rate is ``tally``'s, so its interval is by airspace (an airspace's flights share its traffic);
conflicts and LoS are those that began in the window, per flight hour flown in it. A measured
flight that never ended (still on the ground or in the air at the run's cap) counts as a time-out
and as ``unfinished``.

The capacity in flights per hour per 100 km² is read off these rows by ``sweep.capacity`` (the
rule of every sweep, in log demand).
"""

from __future__ import annotations

import numpy as np

from jaxuam.airspace.state import ABSENT, ARRIVED, TIMED_OUT
from jaxuam.evaluation.demand import DemandTimes
from jaxuam.evaluation.tally import BY_AIRSPACE, ground_delay, success_by_airspace, tally
from jaxuam.sweep.demand.run import Rows
from jaxuam.sweep.demand.spec import DemandSpec


def is_measured(out: dict[str, np.ndarray], times: DemandTimes) -> np.ndarray:
    """(K, F) bool: each airspace's flights due in the window (and placed)."""
    d = out["depart_step"]
    return out["placed"] & (d >= times.warmup_steps) & (d < times.horizon_steps)


def _mean_interval(x: np.ndarray) -> list[float]:
    """A normal 95% interval of the mean of per-airspace values ``x`` (K,)."""
    if len(x) < 2:
        return [float("nan"), float("nan")]
    half = 1.96 * float(np.std(x, ddof=1)) / np.sqrt(len(x))
    return [float(np.mean(x)) - half, float(np.mean(x)) + half]


def cell_row(spec: DemandSpec, out: dict[str, np.ndarray]) -> dict:
    """The statistics of one cell from its airspaces' outputs (``run._outputs``, K rows)."""
    times, physics = spec.times, spec.params.physics
    dt_s = float(physics.dt_s)
    m = is_measured(out, times)
    ended = out["ended_step"] >= 0
    status = np.where(m, np.where(ended, out["status"], TIMED_OUT), ABSENT)
    window_h = out["window_uav_steps"].astype(np.float64) * dt_s / 3600.0
    counted = tally({"status": status, "collided_uav": out["collided_uav"],
                     "collided_obstacle": out["collided_obstacle"],
                     "flight_steps": out["flight_steps"], "flown_m": out["flown_m"],
                     "origin": out["origin"], "dest": out["dest"],
                     "conflicts": out["window_conflicts"], "los_events": out["window_los_events"],
                     "los_severity_sum": out["window_los_severity_sum"],
                     "los_severity_max": out["severity_max"]}, physics, exposure_h=window_h)
    released = m & (out["released_step"] >= 0)
    delay_s = ((out["released_step"] - out["depart_step"]) * dt_s)[released]
    window_s = (times.horizon_steps - times.warmup_steps) * dt_s
    held = out["window_uav_steps"] * dt_s / window_s / spec.area_100km2  # UAVs per 100 km²
    arrived = (status == ARRIVED).sum(axis=1)
    in_window = (out["depart_step"] >= times.warmup_steps) & (out["depart_step"] < times.horizon_steps)
    return {
        **counted,
        BY_AIRSPACE: success_by_airspace(status),
        "measured_flights": int(m.sum()),
        "unfinished": int((m & ~ended).sum()),
        "unplaced": int((in_window & ~out["placed"]).sum()),
        "no_slot": int((m & out["no_slot"]).sum()),
        "beyond_window": int((m & out["beyond_window"]).sum()),
        "not_released": int((m & (out["released_step"] < 0)).sum()),
        "stream_short": int(out["short"].sum()),
        **ground_delay(delay_s),
        "density_held_per_100km2": float(held.mean()),
        "density_held_per_100km2_ci95": _mean_interval(held),
        "throughput_per_h_100km2": float(arrived.sum() / (len(arrived) * spec.hours
                                                           * spec.area_100km2)),
        **_holding(out, m, dt_s, window_s),
        "window_flight_hours": float(window_h.sum()),
        "horizon_started": int(out["window_started"].sum()),
        "horizon_ended": int(out["window_ended"].sum()),
        "horizon_airborne": int(out["window_airborne"].sum()),
        "loop_steps": int(out["steps"].max()),
    }


def _holding(out: dict[str, np.ndarray], m: np.ndarray, dt_s: float, window_s: float) -> dict:
    """Holding at the approach fixes (``airspace.pads``; zeros where the pads do not sequence).

    ``held_share``: the measured flights that held (by airspace); ``holding_mean_s``: their mean
    time held; ``holding_uavs_mean``: the UAVs in the holding stacks, averaged over the window.
    """
    from jaxuam.evaluation.tally import rate

    held = np.where(m, out["held_steps"], 0)
    return {"held_share": rate((held > 0).sum(axis=1), m.sum(axis=1)),
            "holding_mean_s": float(held[held > 0].mean() * dt_s) if (held > 0).any() else 0.0,
            "holding_uavs_mean": float(out["window_held_uav_steps"].mean() * dt_s / window_s)}


def cell_stats(spec: DemandSpec, rows: Rows, outs: dict[tuple[str, float], dict]) -> list[dict]:
    """One row per (controller, density, demand), in ``spec.cells()`` order."""
    table = []
    for label, dens, demand in spec.cells():
        out = outs[(label, demand)]
        di = spec.sweep.densities.index(dens)
        sel = np.flatnonzero((rows.density == di) & rows.valid)
        sel = sel[np.argsort(rows.episode[sel], kind="stable")]
        cell = {k: np.asarray(v)[sel] for k, v in out.items()}
        placed = cell["placed_zones"]
        table.append({"controller": label, "density": spec.sweep.label(dens),
                      "demand_per_h_100km2": demand, "uav_slots": spec.slots(demand),
                      "stream_slots": spec.n_flights(demand),
                      **cell_row(spec, cell),
                      "placed_static": float(placed[:, 0].mean()),
                      "placed_dynamic": float(placed[:, 1].mean()),
                      "placed_ppz": float(placed[:, 2].mean())})
    return table
