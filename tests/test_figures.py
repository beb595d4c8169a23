"""What the figures show, from hand-made sweep rows (no jit).

The density figures' tick labels do not run into each other.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from jaxuam import plots  # noqa: E402
from jaxuam.evaluation.tally import FIGURE_METRICS  # noqa: E402
from jaxuam.sweep.stats import traffic_density  # noqa: E402


@pytest.fixture
def figures(monkeypatch):
    """The figures the plotting functions would save, kept open (nothing is written)."""
    kept = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: kept.append(fig))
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
