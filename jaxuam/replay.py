"""``python -m jaxuam.replay``: watch one episode flown by each chosen controller, side by side.

The episode is a sweep cell's: the same airspace that ``sweep_capacity.py`` flies for the same
map (or area), density, N, seed and episode number (``sweep.batch.episode_key``), so a cell of a
finished sweep can be replayed with ``--sweep RUN`` (its spec is read from ``RUN/sweep.json``:
its airspace, seed and placement; ``--n``, ``--density``, ``--episode`` and ``--controllers``
must name what it flew).
Every controller flies the same episode. Written: the animation (``.gif`` with matplotlib's
Pillow writer, ``.mp4`` with ffmpeg when it is on the PATH or ``imageio-ffmpeg`` is installed)
and, next to it, a map with every flown track (``<out stem>_tracks.png``). What is drawn:
``jaxuam.render``; a legend under the panels says what each mark is.

    python -m jaxuam.replay --map examples/city.geojson --n 40 --controllers ddpg,mvp --out a.gif
    python -m jaxuam.replay --sweep runs/sweep-city --n 40 --density 180s6d5p --episode 3
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
import sys
import tempfile
from pathlib import Path

from jaxuam.maps import read_map_arg
from jaxuam.runtime import cli, compile_cache
from jaxuam.sweep import spec as sweep_spec

PROG = "python -m jaxuam.replay"

MAX_FRAMES = 240
"""Frames of an animation by default: every ``ceil(steps / MAX_FRAMES)``-th step is drawn."""

FORMATS = (".gif", ".mp4")
"""The animation formats ``--out`` may name."""

LEGEND_COLUMN_IN, LEGEND_ROW_IN = 2.3, 0.17
"""The width of a column and the height of a row of the legend under the panels, inches."""

MAX_WIDTH_PX = 4000
"""The widest panel ``--width-px`` may ask for, pixels."""

MAX_FRAME_SIDE_PX = 2**16
"""The longest side of a frame matplotlib's Agg renderer draws, pixels."""

DEFAULT_SEED = 0
DEFAULT_PLACEMENT = "uniform"
"""``--seed`` and ``--placement`` without ``--sweep`` (with it: the sweep's)."""

DPI = 100
"""Pixels per inch of the animation's figure."""


def parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    p = argparse.ArgumentParser(prog=PROG, formatter_class=cli.HelpFormatter,
                                description=__doc__.split("\n")[0])
    p.add_argument("--map", default=None, metavar="GEOJSON", type=cli.path_arg,
                   help="the map to fly (jaxuam.maps)")
    p.add_argument("--sweep", default=None, metavar="RUN", type=cli.path_arg,
                   help="replay a cell of this finished sweep (its map, area, seed, placement)")
    p.add_argument("--vertiports", default=None, choices=sweep_spec.VERTIPORT_MODES,
                   help="on a map: free pads or pads that sequence (as the sweep's --vertiports; "
                   f"default {sweep_spec.FREE_PADS}; with --sweep, the sweep's)")
    p.add_argument("--area", default=None, help="airspace size in km without a map (10x10)")
    p.add_argument("--n", type=int, default=10, help="UAVs in the airspace")
    p.add_argument("--density", default=None,
                   help="the airspace's obstacles and PPZs, as the sweep labels them: e.g. "
                   "15s2d0p (drawn at random); on a map its own are counted in, the rest drawn "
                   "on top (default: none drawn)")
    p.add_argument("--placement", default=None, choices=sweep_spec.PLACEMENTS,
                   help="where the random obstacles and PPZs of --density go: anywhere in the "
                   f"airspace, or along the UAVs' trips (as the sweep's --placement; default "
                   f"{DEFAULT_PLACEMENT}; with --sweep, "
                   "the sweep's)")
    p.add_argument("--episode", type=int, default=0, help="episode number within the cell")
    p.add_argument("--seed", type=int, default=None,
                   help=f"PRNG seed of the episodes, as the sweep's (default {DEFAULT_SEED}; with "
                   "--sweep the sweep's)")
    p.add_argument("--controllers", default="ddpg,mvp",
                   help="comma list of controllers, each flown on the same episode")
    p.add_argument("--policy", default=None, metavar="RUN", type=cli.path_arg,
                   help="run folder of the ddpg policy (default: the shipped one)")
    p.add_argument("--out", default="replay.gif", type=cli.path_arg, help="the animation: .gif or .mp4")
    p.add_argument("--fps", type=int, default=12, help="frames per second")
    p.add_argument("--every", type=int, default=None,
                   help=f"steps per frame (default: at most {MAX_FRAMES} frames)")
    p.add_argument("--width-px", type=int, default=480,
                   help=f"width of each controller's panel (100 to {MAX_WIDTH_PX})")
    cli.add_compile_cache_flag(p)
    return p


def parse_density(label: str | None, fixed: tuple[int, int, int] = (0, 0, 0),
                  ) -> sweep_spec.Density:
    """``--density`` as the random entities drawn: ``"15s2d0p"`` -> ``Density(15, 2, 0)``.

    The label counts the airspace's entities as the sweep labels them: on a map (``fixed``, its
    own static, dynamic obstacles and PPZs) the map's included, so ``"180s6d5p"`` on a map of
    180, 6 and 5 draws none. ``None``: none drawn. ``InputError`` otherwise.
    """
    if label is None:
        return sweep_spec.Density(0, 0, 0)
    m = re.fullmatch(r"(\d+)s(\d+)d(\d+)p", label.strip())
    if not m:
        raise cli.InputError(f"--density: cannot read {label!r}; give e.g. 0s0d0p or 15s2d0p")
    extra = [int(g) - f for g, f in zip(m.groups(), fixed, strict=True)]
    if min(extra) < 0:
        own = sweep_spec.Density(*fixed).label
        raise cli.InputError(f"--density {label}: the map holds {own} of its own, and a density "
                             f"on a map counts them (as the sweep's labels do): give at least {own}")
    return sweep_spec.Density(*extra)


def spec_of(args: argparse.Namespace) -> tuple[sweep_spec.SweepSpec, sweep_spec.Density]:
    """The one-cell-per-controller ``SweepSpec`` of the episode, and its random density.

    With ``--sweep``: a cell the sweep flew (``sweep_cell``), in its airspace.
    """
    controllers = tuple(c.strip() for c in args.controllers.split(",") if c.strip())
    seed = DEFAULT_SEED if args.seed is None else args.seed
    placement, where, saved = args.placement or DEFAULT_PLACEMENT, {}, None
    vertiports = args.vertiports or sweep_spec.FREE_PADS
    if args.episode < 0 or args.n < 1:
        raise cli.InputError("--episode must be >= 0 and --n >= 1")
    if args.sweep is not None:
        saved, vertiports = sweep_of(args)
        seed, placement = saved.seed, saved.placement
        if saved.map_path:
            args.map = saved.map_path
        else:
            where = {"area_m": saved.area_m}
    on_map = read_map_arg(args.map, args.area, "--area")
    fixed = (0, 0, 0) if on_map is None else (len(on_map.static), len(on_map.dyn_a),
                                              len(on_map.ppz))
    density = parse_density(args.density, fixed)
    if saved is not None:
        check_cell(saved, args, controllers, density, fixed)
    cli.check_seed(seed)
    try:
        if on_map is not None or not where:
            where = sweep_spec.airspace_fields(on_map, args.map, args.area, vertiports)
        spec = sweep_spec.SweepSpec(ns=(args.n,), densities=(density,), controllers=controllers,
                                    episodes=args.episode + 1, seed=seed, placement=placement,
                                    **where)
        sweep_spec.check_spec(spec)
    except ValueError as err:
        raise cli.InputError(str(err)) from err
    return spec, density


def sweep_of(args: argparse.Namespace) -> tuple[sweep_spec.SweepSpec, str]:
    """The ``SweepSpec`` of ``--sweep`` and its vertiports; ``InputError`` for a flag it decides.

    Those are ``--map`` and ``--area``, and a ``--seed``, ``--placement`` or ``--vertiports``
    other than its own.
    """
    run = Path(args.sweep)
    saved, vertiports = _sweep_spec(run)
    for flag in ("map", "area"):
        if getattr(args, flag) is not None:
            raise cli.InputError(f"--{flag} and --sweep: the sweep gives the airspace ("
                                 f"{_airspace(saved)}); give one of them")
    for flag, own in (("seed", saved.seed), ("placement", saved.placement),
                      ("vertiports", vertiports)):
        given = getattr(args, flag)
        if given is not None and given != own:
            raise cli.InputError(f"--{flag} {given}: the sweep {run} flew {flag} {own}; leave "
                                 f"--{flag} out to replay it")
    return saved, vertiports


def check_cell(saved: sweep_spec.SweepSpec, args: argparse.Namespace,
               controllers: tuple[str, ...], density: sweep_spec.Density,
               fixed: tuple[int, int, int]) -> None:
    """``InputError`` for a cell, episode or controller of ``--sweep`` that it did not fly.

    The message says what the sweep had (densities labelled with the map's ``fixed`` counts).
    """
    run = Path(args.sweep)
    if args.n not in saved.ns:
        raise cli.InputError(f"--n {args.n}: the sweep {run} flew N = {_ranges(saved.ns)}")
    if density not in saved.densities:
        raise cli.InputError(f"--density {args.density}: the sweep {run} flew "
                             f"{', '.join(d.plus(fixed).label for d in saved.densities)}")
    episodes = saved.episodes_of(args.n)
    if args.episode >= episodes:
        raise cli.InputError(f"--episode {args.episode}: the sweep {run} flew episodes "
                             f"0..{episodes - 1} of N = {args.n}")
    missing = [c for c in controllers if c not in saved.controllers]
    if missing:
        raise cli.InputError(f"--controllers {','.join(missing)}: the sweep {run} flew "
                             f"{','.join(saved.controllers)}")


def _ranges(values: tuple[int, ...]) -> str:
    """Sorted ints as ``--n`` writes them: ``1..20, 25, 30..32``."""
    parts, start = [], None
    for i, v in enumerate(values):
        start = v if start is None else start
        if i + 1 == len(values) or values[i + 1] != v + 1:
            parts.append(str(v) if v == start else f"{start}..{v}")
            start = None
    return ", ".join(parts)


def _airspace(spec: sweep_spec.SweepSpec) -> str:
    """``the map M`` or ``10 km x 10 km``."""
    if spec.map_path:
        return f"the map {spec.map_path}"
    return f"{spec.area_m / 1000:g} km x {spec.area_m / 1000:g} km"


def _sweep_spec(run: Path) -> tuple[sweep_spec.SweepSpec, str]:
    """The ``SweepSpec`` a finished sweep's ``sweep.json`` records, and its vertiports.

    The spec is without a map's scene; the vertiports are a ``VERTIPORT_MODES`` entry (a sweep
    without a map, or from before they were recorded, had free ones).

    ``InputError`` if there is none, or if it does not say what the sweep flew.
    """
    try:
        data = json.loads((run / "sweep.json").read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as err:
        raise cli.InputError(f"--sweep {run}: no finished sweep there ({err})") from None
    saved = data.get("spec") if isinstance(data, dict) else None
    try:
        return _saved_spec(saved), _saved_vertiports(saved)
    except ValueError as err:
        raise cli.InputError(f"--sweep {run}: {run / 'sweep.json'} does not record a sweep's spec "
                             f"({err})") from None


def _saved_spec(saved) -> sweep_spec.SweepSpec:
    """``sweep.json``'s ``spec`` as a ``SweepSpec``; ``ValueError`` naming what is malformed."""
    def field(name: str, kind, optional: bool = False):
        if not isinstance(saved, dict):
            raise ValueError("no 'spec' object")
        if name not in saved:
            if optional:
                return None
            raise ValueError(f"no {name!r}")
        value = saved[name]
        if (value is None and optional) or (isinstance(value, kind)
                                            and not isinstance(value, bool)):
            return value
        raise ValueError(f"{name!r} is {value!r}")

    def ints(values, name: str, lo: int) -> tuple[int, ...]:
        if not values or not all(isinstance(v, int) and not isinstance(v, bool) and v >= lo
                                 for v in values):
            raise ValueError(f"{name!r} is {values!r}")
        return tuple(values)

    ns = ints(field("ns", list), "ns", 1)
    densities = []
    for d in field("densities", list):
        if not isinstance(d, dict):
            raise ValueError(f"a density is {d!r}")
        densities.append(sweep_spec.Density(*ints([d.get(k) for k in ("static", "dynamic", "ppz")],
                                                  "densities", 0)))
    controllers = field("controllers", list)
    if not controllers or not all(isinstance(c, str) for c in controllers):
        raise ValueError(f"'controllers' is {controllers!r}")
    placement = field("placement", str)
    if placement not in sweep_spec.PLACEMENTS:
        raise ValueError(f"'placement' is {placement!r}")
    flights, episodes = field("flights", int, True), field("episodes", int, True)
    if flights is None and episodes is None:
        raise ValueError("no 'episodes' or 'flights'")
    return sweep_spec.SweepSpec(
        ns=ns, densities=tuple(densities), controllers=tuple(controllers),
        episodes=episodes or 1, flights=flights,
        min_episodes=field("min_episodes", int, True) or sweep_spec.MIN_EPISODES,
        area_m=float(field("area_m", int | float)), seed=field("seed", int), placement=placement,
        map_path=field("map", str, True))


def _saved_vertiports(saved: dict) -> str:
    """``sweep.json``'s ``spec.vertiports``; ``ValueError`` for one that is not a mode."""
    value = saved.get("vertiports") or sweep_spec.FREE_PADS
    if value not in sweep_spec.VERTIPORT_MODES:
        raise ValueError(f"'vertiports' is {value!r}")
    return value


def last_step(traj: dict) -> int:
    """The first step at which no UAV flies, holds or waits any more (the episode's end)."""
    import numpy as np

    from jaxuam.airspace.state import FLYING, HOLDING, WAITING

    in_play = np.isin(traj["status"], (FLYING, WAITING, HOLDING)).any(axis=1)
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
    tmp = partial_path(out)
    try:
        anim.save(tmp, writer=writer)
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)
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


def tracks_path(out: Path) -> Path:
    """The map of the flown tracks written beside the animation ``out``."""
    return out.with_name(out.stem + "_tracks.png")


def partial_path(out: Path) -> Path:
    """Where the animation is written before it is renamed to ``out``."""
    return out.with_name(out.stem + ".partial" + out.suffix)


def check_out(out: Path) -> None:
    """``InputError`` for an animation that cannot be written here, before anything flies.

    Its format, its folder (there, and writable: a file is made and removed in it), and its
    files (the animation, its partial file, the tracks), none of which may be a folder.
    """
    from matplotlib import animation

    if out.suffix not in FORMATS:
        raise cli.InputError(f"--out {out}: write a {' or '.join(FORMATS)} file")
    if out.suffix == ".mp4":
        use_bundled_ffmpeg()
    if out.suffix == ".mp4" and not animation.writers.is_available("ffmpeg"):
        raise cli.InputError(f"--out {out}: an .mp4 needs ffmpeg on the PATH (or pip install "
                             "imageio-ffmpeg); write a .gif")
    if not out.parent.is_dir():
        raise cli.InputError(f"--out {out}: no folder {out.parent}")
    for path in (out, partial_path(out), tracks_path(out)):
        if path.is_dir():
            raise cli.InputError(f"--out {out}: {path} is a folder")
    try:
        with tempfile.NamedTemporaryFile(dir=out.parent, prefix=".replay-"):
            pass
    except OSError as err:
        raise cli.InputError(f"--out {out}: cannot write in {out.parent} ({err.strerror})") from None


def frame_px(spec: sweep_spec.SweepSpec, panels: int, width_px: int) -> tuple[int, int]:
    """(width, height) of an animation frame, pixels (as ``animate`` lays it out)."""
    east, north = spec.limits.extent_m
    panel_in = width_px / DPI
    return round(panel_in * panels * DPI), round((panel_in * north / east + 0.5) * DPI)


def check_size(spec: sweep_spec.SweepSpec, args: argparse.Namespace) -> None:
    """``TooLargeError`` / ``InputError`` for a replay that cannot fit, before anything compiles.

    The sweep's estimate of flying its one episode per controller (``sweep_spec.estimate``),
    and what the replay holds beside it: every controller's recorded trajectory and, for a
    ``.gif``, every frame (matplotlib's Pillow writer keeps them until the end).
    """
    from jaxuam.runtime import sizing

    panels = len(spec.controllers)
    width, height = frame_px(spec, panels, args.width_px)
    if max(width, height) > MAX_FRAME_SIDE_PX:
        raise cli.InputError(f"--width-px {args.width_px}: a frame of {panels} panels would be "
                             f"{width:,} x {height:,} px; matplotlib draws at most "
                             f"{MAX_FRAME_SIDE_PX:,} px a side")
    one = dataclasses.replace(spec, episodes=1, flights=None)
    need, seconds = sweep_spec.estimate(one, 1)
    limits = spec.class_limits(spec.uav_class(args.n))
    steps = int(sweep_spec.base_params(spec).physics.max_steps) + 1
    need += panels * steps * 4 * (7 * limits.max_uavs + 2 * limits.max_dynamic)  # the traces
    frames = (MAX_FRAMES if args.every is None else math.ceil(steps / args.every)) + 1
    need += (frames if args.out.endswith(".gif") else 1) * width * height * 4  # RGBA
    sizing.check_fits("this replay", need, seconds, accept_long=False)


def run(args: argparse.Namespace) -> int:
    """Check the input, record every controller's flight, write the animation and the tracks."""
    from jaxuam.plots import plot_map_tracks
    from jaxuam.sweep.cli import load_policies
    from jaxuam.sweep.record import record_cell

    out = Path(args.out)
    check_out(out)
    if args.fps < 1 or (args.every is not None and args.every < 1):
        raise cli.InputError("--fps and --every must be >= 1")
    if not 100 <= args.width_px <= MAX_WIDTH_PX:
        raise cli.InputError(f"--width-px must be in [100, {MAX_WIDTH_PX}], got {args.width_px}")
    spec, density = spec_of(args)
    policies = load_policies(spec, args.policy)
    check_size(spec, args)
    trajs = record_cell(spec, density, args.n, args.episode, policies)
    frames = animate(trajs, out, args.fps, args.every, args.width_px)
    tracks = plot_map_tracks(trajs, tracks_path(out),
                             f"N = {args.n}, {spec.label(density)}, episode {args.episode}")
    for label, traj in trajs.items():
        print(f"{label}: {_tally(traj['status'][-1])}")
    print(f"wrote {out} ({frames} frames) and {tracks}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Parse and run; bad input is one line and exit status 2."""
    args = parser().parse_args(argv)

    def go() -> int:
        compile_cache.enable(args.no_compile_cache)
        return run(args)

    return cli.main_wrapper(PROG, go)


if __name__ == "__main__":
    sys.exit(main())
