"""The demand sweep's figures: safety and the density held against demand, one panel per density."""

from __future__ import annotations

from pathlib import Path

from matplotlib.ticker import NullLocator, ScalarFormatter

from jaxuam import plots  # first: it selects matplotlib's Agg backend
from jaxuam.sweep.capacity import Capacity, Curve

FIGURES = ("demand_success.png", "demand_uav_collision.png", "demand_density_held.png",
           "demand_ground_delay.png")
"""The figures a demand sweep writes."""


def _panels(rows: list[dict]):
    densities = list(dict.fromkeys(r["density"] for r in rows))
    fig, axes = plots.plt.subplots(1, len(densities), figsize=(4.2 * len(densities), 3.6),
                                   sharey=True, squeeze=False)
    return densities, fig, axes[0]


def _series(rows: list[dict], ctrl: str, dens: str, get):
    cell = sorted((r for r in rows if r["controller"] == ctrl and r["density"] == dens),
                  key=lambda r: r["demand_per_h_100km2"])
    x = [r["demand_per_h_100km2"] for r in cell]
    return x, [get(r) for r in cell]


def plot_against_demand(rows: list[dict], path: Path, ylabel: str, value, band=None,
                        threshold: float | None = None,
                        caps: dict[tuple[str, str], Capacity] | None = None,
                        dashed=None, curves: dict[tuple[str, str], Curve] | None = None) -> Path:
    """``value(row)`` against demand, a panel per density.

    ``band(row) -> (lo, hi)``: its interval, shaded; ``dashed(row)``: a second value drawn
    dashed in the same colour; ``threshold``: a line; ``caps``: each capacity
    (``plots.mark_capacity``), with the fitted success ``curves`` and the intervals if given.
    """
    densities, fig, axes = _panels(rows)
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    for ax, dens in zip(axes, densities, strict=True):
        for ctrl in controllers:
            colour = plots.controller_colour(ctrl)
            x, y = _series(rows, ctrl, dens, value)
            curve = (curves or {}).get((ctrl, dens))
            line, = ax.plot(x, y, marker=".", color=colour, label=ctrl,
                            ls="none" if curve is not None else "-")  # the fit is the line
            if dashed is not None:
                ax.plot(x, _series(rows, ctrl, dens, dashed)[1], ls="--", color=line.get_color())
            if band is not None and curve is None:
                _, b = _series(rows, ctrl, dens, band)
                ax.fill_between(x, [v[0] for v in b], [v[1] for v in b], color=line.get_color(),
                                alpha=0.15, lw=0)
            cap = (caps or {}).get((ctrl, dens))
            if cap is not None:
                plots.mark_capacity(ax, cap, line.get_color(), curve=curve)
        if threshold is not None:
            ax.axhline(threshold, color="grey", lw=0.8, ls="--")
        ax.set_xscale("log")
        ax.set_xticks(sorted({r["demand_per_h_100km2"] for r in rows}))
        ax.xaxis.set_major_formatter(ScalarFormatter())
        ax.xaxis.set_minor_locator(NullLocator())
        ax.set_title(dens)
        ax.set_xlabel("demand, flights per hour per 100 km²")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(ylabel)
    axes[-1].legend(fontsize=8)
    fig.tight_layout()
    plots.save_figure(fig, path)
    return path


def write_figures(rows: list[dict], out: Path, threshold: float,
                  caps: dict[tuple[str, str], Capacity],
                  curves: dict[tuple[str, str], Curve] | None = None) -> list[Path]:
    """Every figure of a demand sweep (``FIGURES``) into ``out``; returns their paths."""
    p95 = next(k for k in rows[0] if k.startswith("ground_delay_p"))
    return [
        plot_against_demand(rows, out / FIGURES[0], "UAV success rate",
                            lambda r: r["success"]["rate"], lambda r: r["success"]["ci95"],
                            threshold, caps, curves=curves),
        plot_against_demand(rows, out / FIGURES[1], "UAV-UAV collision rate",
                            lambda r: r["collision_uav"]["rate"],
                            lambda r: r["collision_uav"]["ci95"]),
        plot_against_demand(rows, out / FIGURES[2], "UAVs airborne per 100 km² (time-averaged)",
                            lambda r: r["density_held_per_100km2"],
                            lambda r: r["density_held_per_100km2_ci95"]),
        plot_against_demand(rows, out / FIGURES[3], "ground delay, s (mean; 95th pct dashed)",
                            lambda r: r["ground_delay_mean_s"], dashed=lambda r: r[p95]),
    ]
