"""``python -m jaxuam.replay``: watch one episode flown by each chosen controller, side by side.

The episode is a sweep cell's: the same airspace that ``sweep_capacity.py`` flies for the same
map (or area), density, N, seed and episode number (``sweep.batch.episode_key``), so a cell of a
finished sweep can be replayed with ``--sweep RUN`` (its spec is read from ``RUN/sweep.json``).
Every controller flies the same episode. Written: the animation (``.gif`` with matplotlib's
Pillow writer, ``.mp4`` with ffmpeg when it is on the PATH or ``imageio-ffmpeg`` is installed)
and, next to it, a map with every flown track (``<out stem>_tracks.png``). What is drawn:
``jaxuam.render``; a legend under the panels says what each mark is.

    python -m jaxuam.replay --map examples/city.geojson --n 40 --controllers ddpg,mvp --out a.gif
    python -m jaxuam.replay --sweep runs/sweep-city --n 40 --density 0s0d0p --episode 3
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

from jaxuam.runtime import cli, compile_cache
from jaxuam.sweep import spec as sweep_spec

PROG = "python -m jaxuam.replay"

MAX_FRAMES = 240
"""Frames of an animation by default: every ``ceil(steps / MAX_FRAMES)``-th step is drawn."""

FORMATS = (".gif", ".mp4")
"""The animation formats ``--out`` may name."""

LEGEND_COLUMN_IN, LEGEND_ROW_IN = 2.3, 0.17
"""The width of a column and the height of a row of the legend under the panels, inches."""


def parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    p = argparse.ArgumentParser(prog=PROG, formatter_class=cli.HelpFormatter,
                                description=__doc__.split("\n")[0])
    p.add_argument("--map", default=None, metavar="GEOJSON", help="the map to fly (jaxuam.maps)")
    p.add_argument("--sweep", default=None, metavar="RUN",
                   help="replay a cell of this finished sweep (its map, area, seed, placement)")
    p.add_argument("--area", default=None, help="airspace size in km without a map (10x10)")
    p.add_argument("--n", type=int, default=10, help="UAVs in the airspace")
    p.add_argument("--density", default="0s0d0p",
                   help="obstacles drawn at random (on top of a map's): e.g. 15s2d0p")
    p.add_argument("--placement", default="uniform", choices=sweep_spec.PLACEMENTS,
                   help="where the random obstacles and PPZs of --density go: anywhere in the "
                   "airspace, or along the UAVs' trips (as the sweep's --placement; with --sweep, "
                   "the sweep's)")
    p.add_argument("--episode", type=int, default=0, help="episode number within the cell")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed of the episodes (as the sweep's)")
    p.add_argument("--controllers", default="ddpg,mvp",
                   help="comma list of controllers, each flown on the same episode")
    p.add_argument("--policy", default=None, metavar="RUN",
                   help="run folder of the ddpg policy (default: the shipped one)")
    p.add_argument("--out", default="replay.gif", help="the animation: .gif or .mp4")
    p.add_argument("--fps", type=int, default=12, help="frames per second")
    p.add_argument("--every", type=int, default=None,
                   help=f"steps per frame (default: at most {MAX_FRAMES} frames)")
    p.add_argument("--width-px", type=int, default=480, help="width of each controller's panel")
    cli.add_compile_cache_flag(p)
    return p


def parse_density(label: str) -> sweep_spec.Density:
    """``"15s2d0p"`` -> ``Density(15, 2, 0)``; ``InputError`` otherwise."""
    m = re.fullmatch(r"(\d+)s(\d+)d(\d+)p", label.strip())
    if not m:
        raise cli.InputError(f"--density: cannot read {label!r}; give e.g. 0s0d0p or 15s2d0p")
    return sweep_spec.Density(*(int(g) for g in m.groups()))


def spec_of(args: argparse.Namespace) -> tuple[sweep_spec.SweepSpec, sweep_spec.Density]:
    """The one-cell-per-controller ``SweepSpec`` of the episode, and its density."""
    controllers = tuple(c.strip() for c in args.controllers.split(",") if c.strip())
    density = parse_density(args.density)
    seed, placement, where = args.seed, args.placement, {}
    if args.sweep is not None:
        saved = _sweep_spec(Path(args.sweep))
        seed, placement = saved["seed"], saved["placement"]
        if saved.get("map"):
            args.map = saved["map"]
        else:
            where = {"area_m": float(saved["area_m"])}
    on_map = cli.read_map_arg(args.map, args.area, "--area")
    cli.check_seed(seed)
    if args.episode < 0 or args.n < 1:
        raise cli.InputError("--episode must be >= 0 and --n >= 1")
    try:
        if on_map is not None or not where:
            where = sweep_spec.airspace_fields(on_map, args.map, args.area)
        spec = sweep_spec.SweepSpec(ns=(args.n,), densities=(density,), controllers=controllers,
                                    episodes=args.episode + 1, seed=seed, placement=placement,
                                    **where)
        sweep_spec.check_spec(spec)
    except ValueError as err:
        raise cli.InputError(str(err)) from err
    return spec, density


def _sweep_spec(run: Path) -> dict:
    """The ``spec`` of a finished sweep's ``sweep.json``; ``InputError`` if there is none."""
    try:
        return json.loads((run / "sweep.json").read_text())["spec"]
    except (OSError, KeyError, json.JSONDecodeError) as err:
        raise cli.InputError(f"--sweep {run}: no finished sweep there ({err})") from None


def last_step(traj: dict) -> int:
    """The first step at which no UAV flies or waits any more (the episode's end)."""
    import numpy as np

    from jaxuam.airspace.state import FLYING, WAITING

    in_play = np.isin(traj["status"], (FLYING, WAITING)).any(axis=1)
    return int(np.flatnonzero(in_play)[-1]) + 1 if in_play.any() else 0


def _tally(status) -> str:
    import numpy as np

    from jaxuam.airspace.state import ARRIVED, COLLIDED, ENTERED_PPZ, EXITED

    counts = [int(np.sum(status == s)) for s in (ARRIVED, COLLIDED, ENTERED_PPZ, EXITED)]
    return "arrived {} collided {} PPZ {} exited {}".format(*counts)


def animation_figure(trajs: dict[str, dict], width_px: int):
    """The animation's figure: a panel per controller with its scene drawn, a legend under them.

    Returns ``(figure, axes)``; ``width_px``: the width of each panel.
    """
    import matplotlib.pyplot as plt

    from jaxuam.render import draw_scene, frame_of_trajectory, legend_entries

    first = next(iter(trajs.values()))
    east, north = first["extent_m"]
    panel_w = width_px / 100
    scenes = [frame_of_trajectory(traj, 0) for traj in trajs.values()]
    handles, labels = legend_entries(scenes)
    ncol = max(1, min(len(labels), int(panel_w * len(trajs) / LEGEND_COLUMN_IN)))
    legend_h = LEGEND_ROW_IN * math.ceil(len(labels) / ncol) + 0.1
    height = panel_w * north / east + 0.5 + legend_h
    fig, axes = plt.subplots(1, len(trajs), figsize=(panel_w * len(trajs), height), dpi=100,
                             squeeze=False)
    axes = axes[0]
    for ax, scene in zip(axes, scenes, strict=True):
        draw_scene(ax, scene)
        ax.set_aspect("equal", anchor="S")  # spare height above the map, none above the legend
        ax.set_xticks([])
        ax.set_yticks([])
    fig.legend(handles, labels, loc="lower center", ncol=ncol, fontsize=7, frameon=False,
               borderaxespad=0.2, handletextpad=0.4, columnspacing=1.0)
    fig.tight_layout(rect=(0, legend_h / height, 1, 1))
    return fig, axes


def animate(trajs: dict[str, dict], out: Path, fps: int, every: int | None,
            width_px: int) -> int:
    """Write the side-by-side animation of ``trajs`` to ``out``; returns the frames drawn."""
    import matplotlib.pyplot as plt
    from matplotlib import animation

    from jaxuam.render import draw_moving, frame_of_trajectory

    end = max(last_step(t) for t in trajs.values())
    every = every or max(1, math.ceil(end / MAX_FRAMES))
    steps = list(range(0, end + 1, every))
    if steps[-1] != end:
        steps.append(end)
    fig, axes = animation_figure(trajs, width_px)
    drawn: list = []

    def update(t: int) -> list:
        for a in drawn:
            a.remove()
        drawn.clear()
        for ax, (label, traj) in zip(axes, trajs.items(), strict=True):
            drawn.extend(draw_moving(ax, frame_of_trajectory(traj, t)))
            ax.set_title(f"{label}: {_tally(traj['status'][t])}", fontsize=8)
        return drawn

    anim = animation.FuncAnimation(fig, update, frames=steps, blit=False)
    if out.suffix == ".mp4":
        writer = animation.FFMpegWriter(fps=fps)
    else:
        writer = animation.PillowWriter(fps=fps)
    tmp = out.with_name(out.stem + ".partial" + out.suffix)
    anim.save(tmp, writer=writer)
    tmp.replace(out)
    plt.close(fig)
    return len(steps)


def use_bundled_ffmpeg() -> None:
    """Point matplotlib at ``imageio-ffmpeg``'s ffmpeg when none is on the PATH and it is there.

    (``imageio-ffmpeg`` comes with ``moviepy``, which gymnasium's ``RecordVideo`` needs.)
    """
    import shutil

    import matplotlib

    if shutil.which(matplotlib.rcParams["animation.ffmpeg_path"]):
        return
    try:
        import imageio_ffmpeg
    except ImportError:
        return
    matplotlib.rcParams["animation.ffmpeg_path"] = imageio_ffmpeg.get_ffmpeg_exe()


def check_out(out: Path) -> None:
    """``InputError`` for an animation format that cannot be written here."""
    from matplotlib import animation

    if out.suffix not in FORMATS:
        raise cli.InputError(f"--out {out}: write a {' or '.join(FORMATS)} file")
    if out.suffix == ".mp4":
        use_bundled_ffmpeg()
    if out.suffix == ".mp4" and not animation.writers.is_available("ffmpeg"):
        raise cli.InputError(f"--out {out}: an .mp4 needs ffmpeg on the PATH (or pip install "
                             "imageio-ffmpeg); write a .gif")
    if not out.parent.exists():
        raise cli.InputError(f"--out {out}: no folder {out.parent}")


def run(args: argparse.Namespace) -> int:
    """Check the input, record every controller's flight, write the animation and the tracks."""
    from jaxuam.plots import plot_map_tracks
    from jaxuam.sweep.cli import load_policies
    from jaxuam.sweep.record import record_cell

    out = Path(args.out)
    check_out(out)
    if args.fps < 1 or args.width_px < 100 or (args.every is not None and args.every < 1):
        raise cli.InputError("--fps and --every must be >= 1 and --width-px >= 100")
    spec, density = spec_of(args)
    policies = load_policies(spec, args.policy)
    trajs = record_cell(spec, density, args.n, args.episode, policies)
    frames = animate(trajs, out, args.fps, args.every, args.width_px)
    tracks = plot_map_tracks(trajs, out.with_name(out.stem + "_tracks.png"),
                             f"N = {args.n}, {density.label}, episode {args.episode}")
    for label, traj in trajs.items():
        print(f"{label}: {_tally(traj['status'][-1])}")
    print(f"wrote {out} ({frames} frames) and {tracks}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Parse and run; bad input is one line and exit status 2."""
    compile_cache.quiet_xla_log()
    args = parser().parse_args(argv)

    def go() -> int:
        compile_cache.enable(args.no_compile_cache)
        return run(args)

    return cli.main_wrapper(PROG, go)


if __name__ == "__main__":
    sys.exit(main())
