"""Every figure of the project, drawn with matplotlib's Agg backend into PNG files."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from jaxuam.control import REGISTRY  # noqa: E402
from jaxuam.evaluation.tally import FIGURE_METRICS  # noqa: E402
from jaxuam.runtime.runio import atomic_write_bytes  # noqa: E402

TRAINING_FIGURES = ("training_curves.png", "reward_comparison.png")
"""The figures a training run writes (``plot_training``)."""

SWEEP_FIGURES = ("fig08_crossing_distances.png", "fig09_crossing_speed_accel.png",
                 "fig10_success.png", "fig11_collision.png", "fig12_swarm_itineraries.png",
                 "fig13_swarm_time_series.png")
"""The paper's Figures 8-13, written by every sweep."""

DENSITY_METRICS = tuple((m.key, m.label, m.stem) for m in FIGURE_METRICS)
"""(cell-row key, axis label, file stem) of every metric drawn against traffic density
(``jaxuam.evaluation.tally.METRICS``)."""

METRIC_FIGURES = tuple(f"density_{stem}.png" for _, _, stem in DENSITY_METRICS)
"""The air-traffic figures a sweep writes: one metric against density each (``plot_metric``)."""

TRAINING_PANELS = (
    ("success_rate", "success rate (Fig. 4)"),
    ("collided_rate", "collision rate (Fig. 5)"),
    ("entered_ppz_rate", "PPZ entrance rate (Fig. 6)"),
    ("exited_rate", "exit rate (Fig. 7)"),
)


def save_figure(fig, path: Path) -> None:
    """Write ``fig`` to ``path`` as a PNG (atomically) and close it."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def _lane_series(history: list[dict], lane: int, key: str) -> tuple[np.ndarray, np.ndarray]:
    rows = [r for r in history if r["lane"] == lane]
    episodes = np.cumsum([r["episodes"] for r in rows])
    return episodes, np.array([r[key] for r in rows], dtype=float)


def _label(history: list[dict], lane: int) -> str:
    row = next(r for r in history if r["lane"] == lane)
    return f"{row['reward']} reward, seed {row['seed']}"


def training_title(stage: str) -> str:
    """``"training on stage ppz"``, or ``"training on mixture generalist"`` for a mixture."""
    from jaxuam.airspace.stages import get_stage

    try:
        kind = "mixture" if get_stage(stage).mixture is not None else "stage"
    except ValueError:  # not registered in this process: say the name anyway
        kind = "stage"
    return f"training on {kind} {stage}"


MARKED_POINTS = 50
"""A series of at most this many points has a marker on each (a single point is then drawn)."""


def _marked(n: int) -> dict:
    """``plot`` keywords that draw a marker on each of ``n`` points when they are few."""
    return {"marker": "o", "ms": 3} if n <= MARKED_POINTS else {}


def plot_training(history: list[dict], out_dir: Path, stage: str) -> list[Path]:
    """Training curves against episodes (the paper's Figures 4-7; Figure 3 with several rewards).

    Writes ``training_curves.png`` and, when lanes use different rewards,
    ``reward_comparison.png``, both titled with ``stage`` (the stage or mixture trained).
    Returns the paths written.
    """
    out_dir = Path(out_dir)
    if not history:
        return []
    lanes = sorted({r["lane"] for r in history})
    evaluated = [r for r in history if r.get("eval_score", "") != ""]
    rows = 3 if evaluated else 2
    fig, axes = plt.subplots(rows, 2, figsize=(10, 3.5 * rows), sharex=True)
    for ax, (key, title) in zip(axes[:2].ravel(), TRAINING_PANELS, strict=True):
        for lane in lanes:
            x, y = _lane_series(history, lane, key)
            ax.plot(x, y, label=_label(history, lane), lw=1.2, **_marked(len(x)))
        ax.set_title(title)
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    if evaluated:
        _plot_evaluations(history, lanes, axes[2])
    for ax in axes[-1]:
        ax.set_xlabel("episodes (UAV flights ended)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(training_title(stage))
    paths = [out_dir / TRAINING_FIGURES[0]]
    save_figure(fig, paths[0])
    if len({r["reward"] for r in history}) > 1:
        paths.append(plot_reward_comparison(history, out_dir / TRAINING_FIGURES[1], stage))
    return paths


def _plot_evaluations(history: list[dict], lanes: list[int], axes) -> None:
    """Row 3: the in-loop greedy evaluation: score per lane, and every cell of the first lane."""
    for lane in lanes:
        x, _ = _lane_series(history, lane, "episodes")
        rows = [r for r in history if r["lane"] == lane]
        keep = [i for i, r in enumerate(rows) if r.get("eval_score", "") != ""]
        axes[0].plot(x[keep], [float(rows[i]["eval_score"]) for i in keep],
                     label=_label(history, lane), lw=1.2, **_marked(len(keep)))
    rows = [r for r in history if r["lane"] == lanes[0]]
    x, _ = _lane_series(history, lanes[0], "episodes")
    keep = [i for i, r in enumerate(rows) if r.get("eval_score", "") != ""]
    cells = [k for k in rows[keep[0]] if k.startswith("eval_") and k not in
             ("eval_score", "eval_collided")]
    for k in cells:
        axes[1].plot(x[keep], [float(rows[i][k]) for i in keep], lw=1.0, label=k[len("eval_"):],
                     **_marked(len(keep)))
    axes[0].set_title("greedy evaluation score (best policy kept)")
    axes[1].set_title(f"greedy success per cell ({_label(history, lanes[0])})")
    if len(cells) <= 8:
        axes[1].legend(fontsize=7)
    for ax in axes:
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)


def plot_reward_comparison(history: list[dict], path: Path, stage: str) -> Path:
    """Success rate against episodes, one line (mean over seeds) per reward (the paper's Fig. 3).

    Titled with ``stage``, the stage or mixture trained.
    """
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for reward in sorted({r["reward"] for r in history}):
        lanes = sorted({r["lane"] for r in history if r["reward"] == reward})
        series = [_lane_series(history, lane, "success_rate") for lane in lanes]
        n = min(len(x) for x, _ in series)
        x = np.mean([s[0][:n] for s in series], axis=0)
        y = np.stack([s[1][:n] for s in series])
        ax.plot(x, y.mean(0), label=f"{reward} reward (mean of {len(lanes)} seed(s))",
                **_marked(len(x)))
        if len(lanes) > 1:
            ax.fill_between(x, y.min(0), y.max(0), alpha=0.2)
    ax.set_xlabel("episodes")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(f"dot-product vs distance reward (paper Fig. 3), {training_title(stage)}")
    save_figure(fig, path)
    return path


# --- The capacity sweep (paper, Results) ---------------------------------------------------------

DENSITY_STYLES = ("-", "--", ":", "-.")


def plot_rate_vs_n(rows: list[dict], key: str, ylabel: str, path: Path) -> Path:
    """A rate against N with 95% bands, one line per controller and density (Figs. 10, 11).

    ``key`` names the rate in the sweep's cell rows (``success``, ``collision``, ...).
    """
    fig, ax = plt.subplots(figsize=(8, 5))
    densities = list(dict.fromkeys(r["density"] for r in rows))
    for ctrl in dict.fromkeys(r["controller"] for r in rows):
        for j, dens in enumerate(densities):
            cell = sorted((r for r in rows if r["controller"] == ctrl and r["density"] == dens),
                          key=lambda r: r["n_uavs"])
            if not cell:
                continue
            n = [r["n_uavs"] for r in cell]
            y = np.array([r[key]["rate"] for r in cell])
            lo = np.array([r[key]["ci95"][0] for r in cell])
            hi = np.array([r[key]["ci95"][1] for r in cell])
            base = ctrl.partition("=")[0]
            colour = REGISTRY[base].colour if base in REGISTRY and base == ctrl else None
            style = DENSITY_STYLES[j % len(DENSITY_STYLES)]
            ax.plot(n, y, style, color=colour, marker=".", label=f"{ctrl}, {dens}")
            ax.fill_between(n, lo, hi, color=colour, alpha=0.12, lw=0)
    ax.set_xlabel("UAVs in the airspace (N)")
    ax.set_ylabel(ylabel)
    lows = [r[key]["ci95"][0] for r in rows]
    highs = [r[key]["ci95"][1] for r in rows]
    ax.set_ylim(max(0.0, min(lows) - 0.05) - 0.01, min(1.0, max(highs) + 0.05) + 0.01)
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2, title="controller, density (static s, dynamic d, PPZ p)",
              title_fontsize=7)
    save_figure(fig, path)
    return path


def controller_colour(label: str) -> str | None:
    """A registered controller's colour (``None`` for a labelled policy, ``ddpg=RUN``)."""
    base = label.partition("=")[0]
    return REGISTRY[base].colour if base in REGISTRY and base == label else None


def _metric_series(cell: list[dict], key: str) -> tuple[np.ndarray, np.ndarray | None,
                                                        np.ndarray | None]:
    """Values of ``key`` over a controller's rows, and their 95% bounds where the rows have them."""
    first = cell[0][key]
    if isinstance(first, dict):
        return (np.array([r[key]["rate"] for r in cell]),
                np.array([r[key]["ci95"][0] for r in cell]),
                np.array([r[key]["ci95"][1] for r in cell]))
    y = np.array([r[key] for r in cell], dtype=float)
    if f"{key}_ci95" in cell[0]:
        bounds = np.array([r[f"{key}_ci95"] for r in cell], dtype=float)
        return y, bounds[:, 0], bounds[:, 1]
    return y, None, None


def mark_capacity(ax, cap, colour, scale: float = 1.0, curve=None) -> None:
    """Draw a ``sweep.capacity.Capacity`` on ``ax`` (in the colour ``colour``).

    A dotted line at its value (a triangle on the top edge when above the range), and with its
    fitted ``curve`` the curve, its 95% band and the interval as a bar along the threshold.
    ``scale``: x units per load unit.
    """
    if curve is not None:
        x = curve.loads * scale
        lo, hi = curve.band()
        ax.plot(x, curve.fit, color=colour, lw=1.5)
        ax.fill_between(x, lo, hi, color=colour, alpha=0.15, lw=0)
    if cap.below_range:
        return
    if cap.above_range:
        ax.plot([cap.top * scale], [0.97], marker=">", color=colour, ms=8,
                transform=ax.get_xaxis_transform(), clip_on=False)
    else:
        ax.axvline(cap.value * scale, color=colour, ls=":", lw=1.2)
    if curve is not None:
        ax.plot([cap.inside(cap.lo) * scale, cap.inside(cap.hi) * scale], [cap.threshold] * 2,
                color=colour, lw=4, alpha=0.7, solid_capstyle="butt")


def plot_metric(rows: list[dict], key: str, ylabel: str, path: Path,
                threshold: float | None = None, capacities: dict | None = None,
                log_y: bool = False, curves: dict | None = None) -> Path:
    """One metric against traffic density, a panel per obstacle density, every controller on it.

    The x axis is UAVs per 100 km^2 (the dimensionless traffic density on the top axis); 95%
    bands where the metric has them. With ``threshold`` a horizontal line marks it, and
    ``capacities`` ((controller, density) -> ``sweep.capacity.Capacity``) marks each
    controller's capacity (``mark_capacity``); ``curves`` (the same keys -> ``Curve``) draws
    the fitted success curves and the capacities' intervals too.
    """
    densities = list(dict.fromkeys(r["density"] for r in rows))
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    fig, axes = plt.subplots(1, len(densities), figsize=(4.6 * len(densities), 4.2), sharey=True,
                             squeeze=False)
    per_density = rows[0]["uavs_per_100km2"] / max(rows[0]["traffic_density"], 1e-12)
    per_n = rows[0]["uavs_per_100km2"] / rows[0]["n_uavs"]  # UAVs per 100 km^2 per UAV
    power = _power_of_ten(max(r["traffic_density"] for r in rows))
    for ax, dens in zip(axes[0], densities, strict=True):
        for ctrl in controllers:
            cell = sorted((r for r in rows if r["controller"] == ctrl and r["density"] == dens),
                          key=lambda r: r["n_uavs"])
            if not cell:
                continue
            x = np.array([r["uavs_per_100km2"] for r in cell])
            y, lo, hi = _metric_series(cell, key)
            colour = controller_colour(ctrl)
            curve = (curves or {}).get((ctrl, dens))
            line, = ax.plot(x, y, marker=".", color=colour, label=ctrl,
                            ls="none" if curve is not None else "-")  # the fit is the line
            if lo is not None and curve is None:
                ax.fill_between(x, lo, hi, where=np.isfinite(y), color=line.get_color(),
                                alpha=0.12, lw=0)
            cap = (capacities or {}).get((ctrl, dens))
            if cap is not None:
                mark_capacity(ax, cap, line.get_color(), per_n, curve)
        if threshold is not None:
            ax.axhline(threshold, color="k", ls="--", lw=0.8)
        if log_y:
            ax.set_yscale("symlog", linthresh=0.1)
        ax.set_title(f"density {dens}")
        ax.set_xlabel("UAVs per 100 km$^2$")
        _density_axis(ax, per_density, power)
    axes[0, 0].set_ylabel(ylabel)
    axes[0, 0].legend(fontsize=8)
    note = ""
    if capacities is not None:
        note = "\n" + (f"dashed: threshold {threshold:g}; dots: cells; line and band: fitted "
                       "non-increasing curve (95%); bar: the capacity's 95% interval; "
                       if curves else "") + "dotted: capacity; >: above the range"
    for ax in axes[0]:
        ax.grid(alpha=0.3)
    fig.suptitle(f"{ylabel} against traffic density{note}", y=1.06 + 0.07 * bool(note))
    save_figure(fig, path)
    return path


def _power_of_ten(value: float) -> int:
    """The power of ten of ``value``'s leading digit (0 for zero)."""
    return int(np.floor(np.log10(value))) if value > 0 else 0


TOP_TICKS = 4
"""At most this many intervals between the ticks of the traffic-density (top) axis."""


def _density_axis(ax, per_density: float, power: int) -> None:
    """The top axis of a panel against UAVs per 100 km^2: the dimensionless traffic density.

    Its values are shown in units of ``10**power`` (said in the label), a few ticks of them, so
    that the labels of a small density (0.0012, 0.0014, ...) do not run into each other.
    """
    scale = per_density * 10.0 ** power
    top = ax.secondary_xaxis("top", functions=(lambda v: v / scale, lambda v: v * scale))
    top.xaxis.set_major_locator(MaxNLocator(nbins=TOP_TICKS, steps=[1, 2, 2.5, 5, 10]))
    top.tick_params(labelsize=8)
    unit = rf" ($\times 10^{{{power}}}$)" if power else ""
    top.set_xlabel(rf"traffic density N$\pi$S$^2$/A{unit}", fontsize=8)


def plot_density_metrics(rows: list[dict], out_dir: Path, threshold: float,
                         capacities: dict, curves: dict | None = None) -> list[Path]:
    """Every ``DENSITY_METRICS`` figure of a sweep into ``out_dir``.

    Every figure marks the ``capacities`` (found at ``threshold``); the success figure also the
    threshold itself and the fitted success ``curves`` with the capacities' intervals.
    """
    paths = []
    for (key, label, _), name in zip(DENSITY_METRICS, METRIC_FIGURES, strict=True):
        success = key == "success"
        paths.append(plot_metric(rows, key, label, Path(out_dir) / name,
                                 threshold if success else None, capacities,
                                 log_y=key.endswith("per_flight_hour"),
                                 curves=curves if success else None))
    return paths


def _finish(fig, axes, title: str, path: Path) -> Path:
    """Grid every panel, title the figure, save it; returns ``path``."""
    for ax in np.ravel(axes):
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    save_figure(fig, path)
    return path


def _ppz_distance(traj: dict) -> np.ndarray:
    """(T, U) distance from each UAV to the nearest active PPZ centre, metres."""
    d = np.linalg.norm(traj["pos"][:, :, None, :] - traj["ppz_pos"][None, None], axis=-1)
    return np.where(traj["ppz_active"][None, None], d, np.inf).min(axis=-1)


def _flight_mask(traj: dict) -> np.ndarray:
    """(T, U) True while the UAV flies and at the step it ended (status 0 before the step)."""
    flying = traj["status"] == 0
    return np.concatenate([np.ones_like(flying[:1]), flying[:-1]], axis=0) & (traj["status"] != 6)


def plot_crossing(traj: dict, out_dir: Path, title: str) -> list[Path]:
    """One UAV past one PPZ: distances to destination and PPZ (Fig. 8), speed, acceleration (Fig. 9)."""
    out_dir = Path(out_dir)
    live = _flight_mask(traj)[:, 0]
    t = np.arange(len(live))[live] * traj["dt_s"]
    pos = traj["pos"][live, 0]
    d_dest = np.linalg.norm(pos - traj["dest"][0], axis=-1)
    d_ppz = _ppz_distance(traj)[live, 0]
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    axes[0].plot(t, d_dest)
    axes[0].set(xlabel="time (s)", ylabel="distance to destination (m)", title="(a) Fig. 8a")
    axes[1].plot(t, d_ppz)
    axes[1].axhline(traj["ppz_safety_m"], color="r", ls="--", lw=1, label="PPZ safety distance")
    axes[1].set(xlabel="time (s)", ylabel="distance to PPZ centre (m)", title="(b) Fig. 8b")
    axes[1].legend(fontsize=8)
    _draw_map(axes[2], traj, [0])
    p8 = _finish(fig, axes, title, out_dir / SWEEP_FIGURES[0])
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    speed = np.linalg.norm(traj["vel"][live, 0], axis=-1)
    accel = traj["accel_mps2"][live, 0]
    axes[0].plot(t, speed)
    axes[0].set(xlabel="time (s)", ylabel="speed (m/s)", title="(a) Fig. 9a")
    axes[1].plot(t, accel[:, 0], label="a_x")
    axes[1].plot(t, accel[:, 1], label="a_y")
    axes[1].set(xlabel="time (s)", ylabel="acceleration (m/s^2)", title="(b) Fig. 9b")
    axes[1].legend(fontsize=8)
    return [p8, _finish(fig, axes, title, out_dir / SWEEP_FIGURES[1])]


def _draw_map(ax, traj: dict, uavs: list[int]) -> None:
    """UAV tracks from origin (circle) to destination (star), obstacles and PPZ safety circles.

    A cross marks where a UAV's flight ended in a collision, a PPZ entry or an exit.
    """
    live = _flight_mask(traj)
    for i in uavs:
        p = traj["pos"][live[:, i], i]
        line, = ax.plot(p[:, 0], p[:, 1], lw=1.2, label=f"UAV {i}")
        ax.plot(*traj["origin"][i], "o", color=line.get_color())
        ax.plot(*traj["dest"][i], "*", ms=10, color=line.get_color())
        end = traj["status"][-1, i]
        if end in (2, 3, 4):  # collided, entered a PPZ, left the airspace: mark where
            ax.plot(*p[-1], "x", ms=9, mew=2, color=line.get_color())
    s = traj["static_pos"][traj["static_active"]]
    if len(s):
        ax.plot(s[:, 0], s[:, 1], "ks", ms=4, label="static obstacle")
    dyn = traj["dyn_pos"][:, traj["dyn_active"]]
    for k in range(dyn.shape[1]):
        ax.plot(dyn[:, k, 0], dyn[:, k, 1], "m-", lw=3, alpha=0.4,
                label="dynamic obstacle path" if k == 0 else None)
    for c in traj["ppz_pos"][traj["ppz_active"]]:
        ax.add_patch(plt.Circle(c, traj["ppz_safety_m"], color="r", alpha=0.15))
    ax.set_xlim(0, traj["area_m"])
    ax.set_ylim(0, traj["area_m"])
    ax.set_aspect("equal")
    ax.set(xlabel="x (m)", ylabel="y (m)")
    ax.legend(fontsize=7)


def plot_swarm(traj: dict, out_dir: Path, title: str, n_show: int = 5) -> list[Path]:
    """Several UAVs: itineraries on the map (Fig. 12) and time series (Fig. 13).

    Fig. 13 shows distance to the destination, to the nearest obstacle or UAV, and speed.
    """
    out_dir = Path(out_dir)
    present = np.flatnonzero(traj["status"][0] != 6)[:n_show].tolist()
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    _draw_map(ax, traj, present)
    ax.set_title(title)
    p12 = out_dir / SWEEP_FIGURES[4]
    save_figure(fig, p12)
    live = _flight_mask(traj)
    nearest = np.full(live.shape, np.inf)
    for i in present:
        d_uav = np.linalg.norm(traj["pos"][:, i:i + 1] - traj["pos"], axis=-1)
        d_uav[:, i] = np.inf
        d_uav = np.where(live, d_uav, np.inf)  # ended UAVs have left the airspace
        near = d_uav.min(axis=1)
        if traj["static_active"].any():
            rel = traj["pos"][:, i, None] - traj["static_pos"][traj["static_active"]]
            d_s = np.linalg.norm(rel, axis=-1)
            near = np.minimum(near, d_s.min(axis=1))
        if traj["dyn_active"].any():
            rel = traj["pos"][:, i, None] - traj["dyn_pos"][:, traj["dyn_active"]]
            d_d = np.linalg.norm(rel, axis=-1)
            near = np.minimum(near, d_d.min(axis=1))
        nearest[:, i] = near
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    t_all = np.arange(live.shape[0]) * traj["dt_s"]
    for i in present:
        m = live[:, i]
        d_dest = np.linalg.norm(traj["pos"][m, i] - traj["dest"][i], axis=-1)
        axes[0].plot(t_all[m], d_dest, label=f"UAV {i}")
        axes[1].plot(t_all[m], nearest[m, i])
        axes[2].plot(t_all[m], np.linalg.norm(traj["vel"][m, i], axis=-1))
    axes[0].set(xlabel="time (s)", ylabel="distance to destination (m)", title="(a) Fig. 13a")
    axes[1].set(xlabel="time (s)", ylabel="distance to nearest obstacle or UAV (m)",
                title="(b) Fig. 13b", yscale="log")
    axes[1].axhline(50.0, color="r", ls="--", lw=1, label="50 m safety distance")
    axes[1].legend(fontsize=8)
    axes[2].set(xlabel="time (s)", ylabel="speed (m/s)", title="(c) Fig. 13c")
    axes[0].legend(fontsize=8)
    return [p12, _finish(fig, axes, title, out_dir / SWEEP_FIGURES[5])]


MAP_FIGURE = "map_tracks.png"
"""The figure a sweep on a map writes: the map with one episode's flown tracks."""

MAP_FIGURE_COLUMNS = 3
"""Panels per row of ``plot_map_tracks`` (one per controller)."""


def plot_map_tracks(trajs: dict[str, dict], path: Path, title: str) -> Path:
    """A map (zones, obstacles, vertiports) with every flown track, one panel per controller.

    ``trajs``: recorded episodes (``evaluation.trajectory``) by controller label. A track is
    drawn from departure to where the flight ended, marked there as ``render.draw_ends`` does (a
    star for an arrival; a cross per UAV for a collision, a PPZ entry or an exit); a legend
    under the panels says what each mark is.
    """
    from jaxuam.render import draw_ends, draw_scene, frame_of_trajectory, legend_entries

    first = next(iter(trajs.values()))
    east, north = first["extent_m"]
    cols = min(len(trajs), MAP_FIGURE_COLUMNS)
    rows = -(-len(trajs) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(6.5 * cols, rows * (6.5 * north / east + 0.8)),
                             squeeze=False)
    for ax in axes.ravel()[len(trajs):]:
        ax.set_visible(False)
    scenes = [frame_of_trajectory(traj, 0) for traj in trajs.values()]
    for ax, (label, traj), scene in zip(axes.ravel()[:len(trajs)], trajs.items(), scenes,
                                        strict=True):
        draw_scene(ax, scene)
        ax.set_aspect("equal")
        flying = traj["status"] == 0
        live = flying | np.concatenate([flying[:1], flying[:-1]], axis=0)  # and the end step
        for i in np.flatnonzero(live.any(axis=0)):
            p = traj["pos"][live[:, i], i]
            ax.plot(p[:, 0], p[:, 1], lw=0.6, alpha=0.8)
        draw_ends(ax, traj["pos"][-1], traj["status"][-1], size=36.0, linewidth=1.5)
        ax.set(xlabel="east (m)", ylabel="north (m)", title=label)
    _legend_under(fig, axes.ravel()[:len(trajs)], *legend_entries(scenes, tracks=True),
                  ncol=2 * cols)
    return _finish(fig, axes.ravel()[:len(trajs)], title, Path(path))


def _legend_under(fig, axes, handles: list, labels: list[str], ncol: int) -> None:
    """One legend for the whole figure, just under the lowest of ``axes`` (and its labels)."""
    renderer = fig.canvas.get_renderer()
    for ax in axes:
        ax.apply_aspect()
    bottom = min(ax.get_tightbbox(renderer).y0 for ax in axes)
    y = fig.transFigure.inverted().transform((0.0, bottom))[1]
    fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, y), fontsize=8,
               ncol=min(len(labels), ncol), frameon=False)
