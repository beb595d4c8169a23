"""From per-airspace outcomes to per-cell statistics and the capacity."""

from __future__ import annotations

import numpy as np

from jaxuam.sweep.batch import Batch
from jaxuam.sweep.spec import SweepSpec, base_params
from jaxuam.tally import tally

CELL_FIELDS = ("status", "collided_uav", "collided_obstacle", "flight_steps", "flown_m", "origin",
               "dest", "los_events")
"""The per-airspace outcomes a cell's tally reads."""


def cell_stats(spec: SweepSpec, batch: Batch, out: dict[str, np.ndarray]) -> list[dict]:
    """One row per cell: every rate with its Wilson 95% interval, LoS per flight hour, efficiency."""
    physics = base_params(spec).physics
    dt_s, arrival_m = float(physics.dt_s), float(physics.arrival_radius_m)
    rows = []
    for ci, (ctrl, dens, n) in enumerate(spec.cells()):
        # The cell's airspaces in episode order, whatever the device layout, so that float sums
        # add in the same order on any number of devices.
        sel = np.flatnonzero((batch.cell == ci) & batch.valid)
        sel = sel[np.argsort(batch.episode[sel], kind="stable")]
        counted = tally({k: out[k][sel] for k in CELL_FIELDS}, dt_s, arrival_m)
        placed = out["placed"][sel]
        rows.append({
            "controller": ctrl, "density": dens.label, "n_static": dens.static,
            "n_dynamic": dens.dynamic, "n_ppz": dens.ppz, "n_uavs": n,
            **counted,
            # Mean entities actually placed per airspace (placement leaves out an entity that has
            # no candidate spot clear of every origin and destination).
            "placed_static": float(placed[:, 0].mean()),
            "placed_dynamic": float(placed[:, 1].mean()),
            "placed_ppz": float(placed[:, 2].mean()),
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
