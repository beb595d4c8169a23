"""Draw an airspace: its zones, obstacles and vertiports, and its UAVs at one moment.

One drawing for three uses: a frame of a live state (the gymnasium adapter's ``render``), the
frames of a recorded episode (``jaxuam.replay``'s animation) and the map with every flown track
(``plots.plot_map_tracks``). What is drawn, in metres of the airspace frame:

* PPZs as red discs of their safety radius; static obstacles as dark discs of theirs (and a dot,
  so that a 50 m tower shows on a 45 km map); dynamic obstacles as magenta dots, their paths as
  faint lines; vertiports as blue squares;
* each flying UAV as a dot inside its protected circle (radius ``LOS_SEPARATION_M``), green, or
  red while it is in a loss of separation with another flying UAV; waiting UAVs are not drawn
  (they are on the ground); a flying UAV's destination as a hollow star;
* where a flight ended (``draw_ends``): a filled star for an arrival, a cross for a collision
  (black), a PPZ entry (dark red) or an exit (orange), one per UAV at its own position (both UAVs
  of a collision between two); where crosses of one kind lie closer than a marker's width (two
  UAVs collide within 50 m, far below a pixel of a city map) a number says how many they are;
* a clock (the episode's time) in the corner.

``legend_entries`` explains each of them; the replay's animation and ``plots.plot_map_tracks``
put it under their panels.

A frame is a ``Frame``: the entities at one step as numpy arrays, from a state (``frame_of_state``)
or a recorded trajectory (``frame_of_trajectory``). ``draw`` puts one on a matplotlib axes whose
data limits are the airspace, so a metre maps to the same place in every frame (pixel tests).
It draws on a ``Figure`` of its own (no pyplot), so it leaves the user's matplotlib backend alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PatchCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch

from jaxuam.airspace.state import ARRIVED, COLLIDED, ENTERED_PPZ, EXITED, FLYING, STATUS_NAMES
from jaxuam.config import LOS_SEPARATION_M

COLOURS = {"ppz": "#e41a1c", "static": "#333333", "dynamic": "#c51b7d", "vertiport": "#1f5fbf",
           "uav": "#1a9641", "los": "#d7191c", "ended": "#000000", "ppz_entry": "#99000d",
           "exited": "#e6550d", "arrived": "#1a9641", "background": "#ffffff"}
"""The colour of each kind of thing drawn (pixel tests look for them); ``ended``: a collision."""

ENDED_BADLY = (COLLIDED, ENTERED_PPZ, EXITED)
"""End states marked with a cross where the flight ended."""

END_CROSSES = {COLLIDED: ("ended", "collision: a \u00d7 per UAV (2: two in one place)"),
               ENTERED_PPZ: ("ppz_entry", "PPZ entry"), EXITED: ("exited", "exit from the airspace")}
"""The cross of each ``ENDED_BADLY`` state: its ``COLOURS`` key and its legend text."""

COINCIDE = 0.5
"""Crosses closer than this share of a marker's width are counted (a number beside them)."""


@dataclass(frozen=True)
class Frame:
    """Everything drawn at one step, numpy, metres (active entities only).

    ``pos``, ``dest`` (U, 2) and ``status`` (U,) of every UAV slot; ``in_los`` (U,) flying UAVs
    closer than ``LOS_SEPARATION_M`` to another flying one; ``dyn_path`` (D, 2, 2) the ends of
    each dynamic obstacle's path; ``time_s`` the clock.
    """

    extent_m: tuple[float, float]
    ppz_pos: np.ndarray
    ppz_radius_m: np.ndarray
    static_pos: np.ndarray
    static_radius_m: np.ndarray
    dyn_pos: np.ndarray
    dyn_path: np.ndarray
    vertiports: np.ndarray
    pos: np.ndarray
    dest: np.ndarray
    status: np.ndarray
    in_los: np.ndarray
    time_s: float


def in_los(pos: np.ndarray, status: np.ndarray) -> np.ndarray:
    """(U,) flying UAVs within ``LOS_SEPARATION_M`` of another flying UAV."""
    flying = status == FLYING
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    return flying & np.any((d < LOS_SEPARATION_M) & flying[None, :], axis=1)


def frame_of_state(state, limits, dt_s: float) -> Frame:
    """The ``Frame`` of one (unbatched) ``AirspaceState`` of an airspace with ``limits``."""
    s = {k: np.asarray(v) for k, v in vars(state).items()}
    dyn_pos = np.asarray(state.dyn_pos)
    path = _paths(s["dyn_center"], s["dyn_axis"], s["dyn_half_path"])
    ports = () if limits.scene is None else limits.scene.vertiports
    return Frame(
        extent_m=tuple(float(v) for v in limits.extent_m),
        ppz_pos=s["ppz_pos"][s["ppz_active"]], ppz_radius_m=s["ppz_radius_m"][s["ppz_active"]],
        static_pos=s["static_pos"][s["static_active"]],
        static_radius_m=s["static_radius_m"][s["static_active"]],
        dyn_pos=dyn_pos[s["dyn_active"]], dyn_path=path[s["dyn_active"]],
        vertiports=np.asarray(ports, np.float64).reshape(-1, 2),
        pos=s["pos"], dest=s["dest"], status=s["status"], in_los=in_los(s["pos"], s["status"]),
        time_s=float(s["time"]) * dt_s,
    )


def _paths(center: np.ndarray, axis: np.ndarray, half_m: np.ndarray) -> np.ndarray:
    """(D, 2, 2) the two ends of each dynamic obstacle's path, metres."""
    half = half_m[:, None] * axis
    return np.stack([center - half, center + half], axis=1)


def frame_of_trajectory(traj: dict, t: int) -> Frame:
    """The ``Frame`` of step ``t`` of a recorded episode (``evaluation.trajectory``)."""
    on = traj["dyn_active"]
    pos, status = traj["pos"][t], traj["status"][t]
    return Frame(
        extent_m=tuple(float(v) for v in traj["extent_m"]),
        ppz_pos=traj["ppz_pos"][traj["ppz_active"]],
        ppz_radius_m=traj["ppz_radius_m"][traj["ppz_active"]],
        static_pos=traj["static_pos"][traj["static_active"]],
        static_radius_m=traj["static_radius_m"][traj["static_active"]],
        dyn_pos=traj["dyn_pos"][t][on],
        dyn_path=_paths(traj["dyn_center"], traj["dyn_axis"], traj["dyn_half_path"])[on],
        vertiports=traj["vertiports"], pos=pos, dest=traj["dest"], status=status,
        in_los=in_los(pos, status), time_s=t * traj["dt_s"],
    )


def draw_scene(ax, frame: Frame, dot_px: float = 2.0) -> None:
    """The fixed part of ``frame`` on ``ax``: zones, obstacles, paths, vertiports; axes limits."""
    ax.add_collection(PatchCollection(
        [Circle(c, r) for c, r in zip(frame.ppz_pos, frame.ppz_radius_m, strict=True)],
        facecolor=COLOURS["ppz"], alpha=0.25, edgecolor=COLOURS["ppz"], linewidth=0.8))
    ax.add_collection(PatchCollection(
        [Circle(c, r) for c, r in zip(frame.static_pos, frame.static_radius_m, strict=True)],
        facecolor=COLOURS["static"], edgecolor="none"))
    if len(frame.static_pos):
        ax.scatter(frame.static_pos[:, 0], frame.static_pos[:, 1], s=dot_px, c=COLOURS["static"],
                   marker="s", linewidths=0)
    ax.add_collection(LineCollection(frame.dyn_path, colors=COLOURS["dynamic"], alpha=0.3,
                                     linewidths=1.5))
    if len(frame.vertiports):
        ax.scatter(frame.vertiports[:, 0], frame.vertiports[:, 1], s=8 * dot_px, marker="s",
                   c=COLOURS["vertiport"], linewidths=0, zorder=2.5)  # over arrivals' stars
    ax.set_xlim(0, frame.extent_m[0])
    ax.set_ylim(0, frame.extent_m[1])


def draw_moving(ax, frame: Frame, dot_px: float = 2.0) -> list:
    """The moving part of ``frame`` on ``ax``: UAVs, ends, dynamic obstacles, the clock.

    Returns the artists (an animation removes them before the next frame).
    """
    artists = []
    flying = frame.status == FLYING
    for sel, colour in ((flying & ~frame.in_los, COLOURS["uav"]), (frame.in_los, COLOURS["los"])):
        p = frame.pos[sel]
        artists.append(ax.add_collection(PatchCollection(
            [Circle(c, LOS_SEPARATION_M) for c in p], facecolor="none", edgecolor=colour,
            linewidth=0.8)))
        if len(p):
            artists.append(ax.scatter(p[:, 0], p[:, 1], s=4 * dot_px, c=colour, linewidths=0))
    if flying.any():  # where the flying UAVs are going
        artists.append(ax.scatter(frame.dest[flying, 0], frame.dest[flying, 1], s=10 * dot_px,
                                  marker="*", facecolors="none", edgecolors=COLOURS["uav"],
                                  linewidths=0.8))
    artists.extend(draw_ends(ax, frame.pos, frame.status, 12 * dot_px))
    if len(frame.dyn_pos):
        artists.append(ax.scatter(frame.dyn_pos[:, 0], frame.dyn_pos[:, 1], s=4 * dot_px,
                                  c=COLOURS["dynamic"], linewidths=0))
    artists.append(ax.text(0.01, 0.98, f"t = {frame.time_s:,.0f} s  flying {int(flying.sum())}",
                           transform=ax.transAxes, va="top", ha="left", fontsize=8,
                           bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "none"}))
    return artists


def draw_ends(ax, pos: np.ndarray, status: np.ndarray, size: float = 24.0,
              linewidth: float = 1.0) -> list:
    """Where flights ended: a filled star per arrival, a cross per collision, PPZ entry, exit.

    ``pos`` (U, 2) where each UAV is (an ended UAV stays where its flight ended), ``status`` (U,);
    ``size`` the markers' area in points^2 (``scatter``'s ``s``). Every UAV gets its own marker at
    its own position; crosses of one kind closer than ``COINCIDE`` of a marker's width (at the
    axes' present scale) get a number: how many they are. Returns the artists; each marker set
    has the gid ``end:<status name>`` (``STATUS_NAMES``), each number ``count:<name>``.
    """
    artists = []
    arrived = status == ARRIVED
    if arrived.any():
        artists.append(ax.scatter(pos[arrived, 0], pos[arrived, 1], s=2.5 * size, marker="*",
                                  c=COLOURS["arrived"], linewidths=0, gid="end:arrived", zorder=2))
    for code, (colour, _) in END_CROSSES.items():
        p = pos[status == code]
        if not len(p):
            continue
        artists.append(ax.scatter(p[:, 0], p[:, 1], s=size, marker="x", c=COLOURS[colour],
                                  linewidths=linewidth, gid=f"end:{STATUS_NAMES[code]}", zorder=4))
        for (x, y), k in coinciding(ax, p, COINCIDE * np.sqrt(size)):
            artists.append(ax.annotate(str(k), (x, y), xytext=(3, 3), textcoords="offset points",
                                       fontsize=7, fontweight="bold", color=COLOURS[colour],
                                       gid=f"count:{STATUS_NAMES[code]}", zorder=4))
    return artists


def coinciding(ax, xy: np.ndarray, within_pt: float) -> list[tuple[np.ndarray, int]]:
    """``(first point, count)`` of each group of 2+ of the points ``xy`` (data units) on ``ax``.

    A group: the points within ``within_pt`` points (on the page, at the axes' present scale)
    of its first point.
    """
    ax.apply_aspect()
    at = ax.transData.transform(xy) * 72.0 / ax.figure.dpi  # points on the page
    left = list(range(len(xy)))
    groups = []
    while left:
        first = left[0]
        near = [j for j in left if np.hypot(*(at[j] - at[first])) < within_pt]
        left = [j for j in left if j not in near]
        if len(near) > 1:
            groups.append((xy[first], len(near)))
    return groups


def legend_entries(frames: Sequence[Frame], tracks: bool = False) -> tuple[list, list[str]]:
    """``(handles, labels)`` explaining what ``draw_scene``, ``draw_moving`` and ``draw_ends`` draw.

    The scene's kinds (PPZ, obstacles, dynamic obstacles, vertiports) where any of ``frames``
    holds one; the UAVs' and the ends' always. ``tracks``: for ``plots.plot_map_tracks`` (tracks
    in place of UAVs, destinations and dynamic obstacles' positions). A UAV's handle is a tuple
    (ring and dot), which a legend draws one on top of the other.
    """
    def has(name: str) -> bool:
        return any(len(getattr(f, name)) for f in frames)

    def dot(colour, marker="o", ms=5.0, **kw):
        return Line2D([], [], ls="none", marker=marker, ms=ms, color=colour, **kw)

    entries = []
    if has("ppz_pos"):
        entries.append((Patch(facecolor=COLOURS["ppz"], alpha=0.25, edgecolor=COLOURS["ppz"]),
                        "PPZ (its safety radius)"))
    if has("static_pos"):
        entries.append((dot(COLOURS["static"]), "static obstacle (its safety radius)"))
    if has("dyn_path"):
        path = Line2D([], [], color=COLOURS["dynamic"], alpha=0.3, lw=1.5)
        entries.append((path, "dynamic obstacle's path") if tracks else
                       ((path, dot(COLOURS["dynamic"], ms=3)), "dynamic obstacle, its path"))
    if has("vertiports"):
        entries.append((dot(COLOURS["vertiport"], marker="s", ms=4), "vertiport"))
    if tracks:
        entries.append((Line2D([], [], color="0.4", lw=0.8), "UAV track (a colour per UAV)"))
    else:
        flying = f"flying UAV, its {LOS_SEPARATION_M:g} m protected circle"
        for colour, text in ((COLOURS["uav"], flying), (COLOURS["los"], "UAV in a loss of separation")):
            ring = dot(colour, ms=10, mfc="none", mew=0.8)
            entries.append(((ring, dot(colour, ms=3)), text))
        entries.append((dot(COLOURS["uav"], marker="*", ms=7, mfc="none", mew=0.8),
                        "destination of a flying UAV"))
    entries.append((dot(COLOURS["arrived"], marker="*", ms=7), "arrival"))
    for colour, text in END_CROSSES.values():
        entries.append((dot(COLOURS[colour], marker="x", ms=6, mew=1.2), text))
    return [h for h, _ in entries], [t for _, t in entries]


def render_rgb(frame: Frame, width_px: int = 600) -> np.ndarray:
    """``frame`` as an (H, W, 3) uint8 image, the airspace filling it (W = ``width_px``).

    The axes fill the whole canvas: metre ``(x, y)`` is pixel column ``x / east * W`` and row
    ``(1 - y / north) * H``.
    """
    east, north = frame.extent_m
    height_px = max(int(round(width_px * north / east)), 1)
    dpi = 100
    fig = Figure(figsize=(width_px / dpi, height_px / dpi), dpi=dpi,
                 facecolor=COLOURS["background"])
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_axis_off()
    draw_scene(ax, frame)
    draw_moving(ax, frame)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
