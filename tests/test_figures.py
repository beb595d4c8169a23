"""What the figures show, from hand-made sweep rows, training histories and trajectories (no jit).

The density figures' tick labels do not run into each other; the map of tracks and the replay's
frames have a legend; each UAV of a collision gets its own cross where it is; a training figure
names its stage; an in-loop evaluation drawn once still shows.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from jaxuam import plots, replay  # noqa: E402
from jaxuam.airspace.state import ARRIVED, COLLIDED, ENTERED_PPZ, FLYING  # noqa: E402
from jaxuam.evaluation.tally import FIGURE_METRICS  # noqa: E402
from jaxuam.render import draw_moving, draw_scene, frame_of_trajectory  # noqa: E402
from jaxuam.sweep.stats import traffic_density  # noqa: E402


@pytest.fixture
def figures(monkeypatch):
    """The figures the plotting functions would save, kept open (nothing is written)."""
    kept = []
    monkeypatch.setattr(plots, "save_figure", lambda fig, path: kept.append(fig))
    yield kept
    for fig in kept:
        plt.close(fig)


# ------------------------------------------------------------- metrics against density -----

def _sweep_rows(ns, area_m2: float) -> list[dict]:
    """Cell rows of two controllers on two densities, every figure's metric in them."""
    rows = []
    for ctrl in ("straight", "mvp"):
        for dens in ("0s0d0p", "15s2d0p"):
            for n in ns:
                row = {"controller": ctrl, "density": dens, "n_uavs": n,
                       **traffic_density(n, area_m2)}
                v = 0.9 - 0.001 * n
                for m in FIGURE_METRICS:
                    if m.interval == "wilson":
                        row[m.key] = {"rate": v, "ci95": [v - 0.1, v + 0.05], "count": n}
                    elif m.interval == "poisson":
                        row[m.key], row[f"{m.key}_ci95"] = v, [v / 2, 2 * v]
                    else:
                        row[m.key] = v
                rows.append(row)
    return rows


def _all_axes(fig) -> list:
    """Every axes of ``fig``, the secondary (top) axes of its panels too."""
    return [a for ax in fig.axes for a in (ax, *ax.child_axes)]


def _overlapping_labels(fig) -> list[tuple[str, str]]:
    """Pairs of neighbouring x tick labels, on any axes of ``fig``, whose drawn boxes intersect."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    pairs = []
    for ax in _all_axes(fig):
        labels = [t for t in ax.get_xticklabels() if t.get_visible() and t.get_text()]
        boxes = [t.get_window_extent(renderer) for t in labels]
        order = np.argsort([b.x0 for b in boxes])
        for i, j in zip(order[:-1], order[1:], strict=True):
            if boxes[i].x1 > boxes[j].x0:
                pairs.append((labels[i].get_text(), labels[j].get_text()))
    return pairs


@pytest.mark.parametrize("ns, area_m2", [
    ((1, 2), 1e8),  # 0.0007-0.0014 on the top axis
    ((2,), 45_000 * 25_000),  # one N on the example city: 0.000118, 0.000120, ... ran together
    ((10, 20), 45_000 * 25_000),  # 0.0005, 0.0006, ... ran together
    (tuple(range(1, 65, 9)), 1e8),  # the default sweep's range
    ((1, 50, 100, 200), 45_000 * 25_000),
])
def test_density_axes_tick_labels_do_not_overlap(figures, tmp_path, ns, area_m2):
    rows = _sweep_rows(ns, area_m2)
    plots.plot_density_metrics(rows, tmp_path, 0.8, {})
    assert len(figures) == len(plots.METRIC_FIGURES)
    for fig in figures:
        assert _overlapping_labels(fig) == []
        tops = [ax for ax in _all_axes(fig) if "traffic density" in ax.get_xlabel()]
        assert len(tops) == 2  # one per obstacle density
        for top in tops:
            texts = [t.get_text() for t in top.get_xticklabels() if t.get_text()]
            assert len(texts) >= 2 and len(set(texts)) == len(texts)  # distinct values


def test_density_top_axis_is_the_traffic_density(figures, tmp_path):
    rows = _sweep_rows((1, 2), 1e8)
    plots.plot_density_metrics(rows, tmp_path, 0.8, {})
    ax = figures[0].axes[0]
    top, = ax.child_axes
    assert top.get_xlabel().startswith("traffic density")
    assert r"\times 10^{-3}" in top.get_xlabel()
    # 1 and 2 UAVs per 100 km^2 are N pi S^2 / A = 0.707e-3 and 1.414e-3 on the top axis.
    figures[0].canvas.draw()
    per = [traffic_density(n, 1e8)["traffic_density"] / n for n in (1, 2)]
    np.testing.assert_allclose(np.array(top.get_xlim()) * 1e-3, np.array(ax.get_xlim()) * per[0])
    assert per[0] == pytest.approx(per[1])
    assert ax.get_xlabel() == "UAVs per 100 km$^2$"


# ------------------------------------------------------------- tracks, frames, crosses -----

def _trajectory() -> dict:
    """Four UAVs on a 10 km square: 0 and 1 collide 30 m apart, 2 arrives, 3 enters the PPZ."""
    steps, n = 30, 4
    t = np.minimum(np.arange(steps), 20)[:, None]
    pos = np.zeros((steps, n, 2))
    pos[:, 0] = np.concatenate([1000 + 100 * t, np.full_like(t, 5000)], axis=1)
    pos[:, 1] = np.concatenate([5030 - 100 * t, np.full_like(t, 5020)], axis=1)
    pos[:, 2] = np.stack([np.full(steps, 2000.0), 1000 + 200 * np.minimum(np.arange(steps), 25)], 1)
    pos[:, 3] = np.stack([np.full(steps, 8000.0), 9000 - 150 * np.minimum(np.arange(steps), 10)], 1)
    status = np.full((steps, n), FLYING)
    status[20:, :2] = COLLIDED
    status[25:, 2] = ARRIVED
    status[10:, 3] = ENTERED_PPZ
    return {
        "pos": pos, "vel": np.zeros_like(pos), "accel_mps2": np.zeros_like(pos), "status": status,
        "origin": pos[0], "dest": np.array([[9000.0, 5000], [500, 5000], [2000, 6000], [8000, 2000]]),
        "static_pos": np.array([[3000.0, 3000]]), "static_active": np.array([True]),
        "static_radius_m": np.array([50.0]),
        "ppz_pos": np.array([[8000.0, 7000]]), "ppz_active": np.array([True]),
        "ppz_radius_m": np.array([1000.0]), "ppz_safety_m": 1000.0,
        "dyn_pos": np.stack([[[4000.0 + 50 * k, 2000]] for k in range(steps)]),
        "dyn_active": np.array([True]), "dyn_center": np.array([[4500.0, 2000]]),
        "dyn_axis": np.array([[1.0, 0]]), "dyn_half_path": np.array([1500.0]),
        "extent_m": np.array([10_000.0, 10_000.0]),
        "vertiports": np.array([[1000.0, 5000], [9000, 5000]]),
        "dt_s": 1.0, "area_m": 10_000.0, "name": "",
    }


def _by_gid(ax, gid: str) -> list:
    return [a for a in (*ax.collections, *ax.texts) if a.get_gid() == gid]


def _legend_texts(fig) -> list[str]:
    assert len(fig.legends) == 1
    return [t.get_text() for t in fig.legends[0].get_texts()]


def _assert_two_crosses_and_a_count(ax, traj: dict) -> None:
    """UAVs 0 and 1 collided: a cross each at its own position, and a "2" (they coincide)."""
    crosses, = _by_gid(ax, "end:collided")
    np.testing.assert_allclose(crosses.get_offsets(), traj["pos"][-1, :2])
    assert crosses.get_paths() and len(crosses.get_offsets()) == 2
    assert [t.get_text() for t in _by_gid(ax, "count:collided")] == ["2"]
    ppz, = _by_gid(ax, "end:entered_ppz")
    np.testing.assert_allclose(ppz.get_offsets(), traj["pos"][-1, 3:])
    arrived, = _by_gid(ax, "end:arrived")
    np.testing.assert_allclose(arrived.get_offsets(), traj["pos"][-1, 2:3])


SCENE_ENTRIES = ("PPZ", "static obstacle", "dynamic obstacle", "vertiport", "arrival",
                 "collision", "PPZ entry", "exit")


def test_map_tracks_have_a_legend_and_a_cross_per_colliding_uav(figures, tmp_path):
    traj = _trajectory()
    plots.plot_map_tracks({"mvp": traj, "straight": traj}, tmp_path / "m.png", "t")
    fig, = figures
    texts = _legend_texts(fig)
    for entry in (*SCENE_ENTRIES, "UAV track"):
        assert any(t.startswith(entry) for t in texts), (entry, texts)
    for ax in fig.axes[:2]:
        _assert_two_crosses_and_a_count(ax, traj)


def test_replay_frames_have_a_legend_and_a_cross_per_colliding_uav():
    traj = _trajectory()
    fig, axes = replay.animation_figure({"mvp": traj, "straight": traj}, width_px=200)
    try:
        texts = _legend_texts(fig)
        for entry in (*SCENE_ENTRIES, "flying UAV", "UAV in a loss of separation",
                      "destination of a flying UAV"):
            assert any(t.startswith(entry) for t in texts), (entry, texts)
        fig.canvas.draw()  # the legend fits under the panels, inside the figure
        legend = fig.legends[0].get_window_extent()
        assert legend.y0 >= 0 and legend.y1 <= min(ax.get_window_extent().y0 for ax in axes)
        draw_moving(axes[0], frame_of_trajectory(traj, 29))
        _assert_two_crosses_and_a_count(axes[0], traj)
    finally:
        plt.close(fig)


def test_crosses_apart_get_no_count_and_a_scene_without_zones_lists_none():
    traj = _trajectory()
    traj["pos"][20:, 1] = [7000.0, 5000.0]  # UAV 1 ended 4 km from UAV 0
    for k in ("static_active", "ppz_active", "dyn_active"):
        traj[k] = np.zeros_like(traj[k])
    traj["vertiports"] = np.zeros((0, 2))
    fig, axes = replay.animation_figure({"mvp": traj}, width_px=200)
    try:
        texts = _legend_texts(fig)
        for entry in ("PPZ (", "static obstacle", "dynamic obstacle", "vertiport"):
            assert not any(t.startswith(entry) for t in texts), (entry, texts)
        draw_scene(axes[0], frame_of_trajectory(traj, 0))
        draw_moving(axes[0], frame_of_trajectory(traj, 29))
        assert len(_by_gid(axes[0], "end:collided")[0].get_offsets()) == 2
        assert _by_gid(axes[0], "count:collided") == []
    finally:
        plt.close(fig)


# ------------------------------------------------------------------ training figures -----

def _history(chunks: int, evaluated_at: tuple[int, ...], rewards=("dot",)) -> list[dict]:
    """Rows as ``training.driver.chunk_rows`` writes them: a lane per reward, two eval cells."""
    rows = []
    for c in range(1, chunks + 1):
        for lane, reward in enumerate(rewards):
            row = {"chunk": c, "lane": lane, "seed": 0, "reward": reward, "episodes": 10,
                   "success_rate": 0.1 * c, "collided_rate": 0.1, "entered_ppz_rate": 0.05,
                   "exited_rate": 0.0, "eval_score": "", "eval_collided": "", "eval_free": "",
                   "eval_ppz": ""}
            if c in evaluated_at:
                row.update(eval_score=0.6, eval_collided=0.1, eval_free=0.7, eval_ppz=0.5)
            rows.append(row)
    return rows


@pytest.mark.parametrize("stage, kind", [("ppz", "stage"), ("generalist", "mixture")])
def test_training_figures_name_their_stage(figures, tmp_path, stage, kind):
    paths = plots.plot_training(_history(3, (3,), rewards=("dot", "distance")), tmp_path, stage)
    assert [p.name for p in paths] == list(plots.TRAINING_FIGURES)
    curves, comparison = figures
    assert curves._suptitle.get_text() == f"training on {kind} {stage}"
    assert f"training on {kind} {stage}" in comparison.axes[0].get_title()


def _shows_data(line) -> bool:
    """A line is seen: two points or more, or a marker on its one point."""
    return len(line.get_xdata()) > 1 or line.get_marker() not in (None, "None", "", " ")


@pytest.mark.parametrize("chunks, evaluated_at", [(3, (3,)), (1, (1,)), (5, (2, 4))])
def test_every_panel_shows_its_points_even_one(figures, tmp_path, chunks, evaluated_at):
    plots.plot_training(_history(chunks, evaluated_at), tmp_path, "ppz")
    fig, = figures
    axes = fig.axes
    assert len(axes) == 6
    for ax in axes:
        assert ax.lines and all(_shows_data(line) for line in ax.lines), ax.get_title()
    cells = axes[5]
    assert cells.get_title().startswith("greedy success per cell")
    assert sorted(len(line.get_xdata()) for line in cells.lines) == [len(evaluated_at)] * 2
