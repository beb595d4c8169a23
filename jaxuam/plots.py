"""Every figure of the project, drawn with matplotlib's Agg backend into PNG files."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jaxuam.runio import atomic_write_bytes  # noqa: E402

TRAINING_PANELS = (
    ("success_rate", "success rate (Fig. 4)"),
    ("collided_rate", "collision rate (Fig. 5)"),
    ("entered_ppz_rate", "PPZ entrance rate (Fig. 6)"),
    ("exited_rate", "exit rate (Fig. 7)"),
)


def _save(fig, path: Path) -> None:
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


def plot_training(history: list[dict], out_dir: Path) -> list[Path]:
    """Training curves against episodes (the paper's Figures 4-7; Figure 3 with several rewards).

    Writes ``training_curves.png`` and, when lanes use different rewards,
    ``reward_comparison.png``. Returns the paths written.
    """
    out_dir = Path(out_dir)
    if not history:
        return []
    lanes = sorted({r["lane"] for r in history})
    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
    for ax, (key, title) in zip(axes.ravel(), TRAINING_PANELS, strict=True):
        for lane in lanes:
            x, y = _lane_series(history, lane, key)
            ax.plot(x, y, label=_label(history, lane), lw=1.2)
        ax.set_title(title)
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("episodes (UAV flights ended)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"training on stage {history[0].get('stage', '')}".strip())
    paths = [out_dir / "training_curves.png"]
    _save(fig, paths[0])
    if len({r["reward"] for r in history}) > 1:
        paths.append(plot_reward_comparison(history, out_dir / "reward_comparison.png"))
    return paths


def plot_reward_comparison(history: list[dict], path: Path) -> Path:
    """Success rate against episodes, one line (mean over seeds) per reward (the paper's Fig. 3)."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for reward in sorted({r["reward"] for r in history}):
        lanes = sorted({r["lane"] for r in history if r["reward"] == reward})
        series = [_lane_series(history, lane, "success_rate") for lane in lanes]
        n = min(len(x) for x, _ in series)
        x = np.mean([s[0][:n] for s in series], axis=0)
        y = np.stack([s[1][:n] for s in series])
        ax.plot(x, y.mean(0), label=f"{reward} reward (mean of {len(lanes)} seed(s))")
        if len(lanes) > 1:
            ax.fill_between(x, y.min(0), y.max(0), alpha=0.2)
    ax.set_xlabel("episodes")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title("dot-product vs distance reward (paper Fig. 3)")
    _save(fig, path)
    return path
