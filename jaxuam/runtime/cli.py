"""What both command-line tools share: one input error, progress, output folders, size checks.

* ``InputError``: bad input; ``main_wrapper`` prints it as one line and exits with status 2.
* ``Progress``: a live bar on a terminal; on a pipe or file one plain line every few seconds.
* ``OutputFolder``: refuses an existing run unless told to overwrite (or resume), clears it, and
  marks the folder ``INCOMPLETE`` until every file of the run is written, so a folder never mixes
  two runs' files and an interrupted one says so.
* ``check_fits``: refuses, before anything compiles, a run whose estimated memory exceeds the
  machine's or whose estimated time is beyond ``LONG_RUN_S`` (unless accepted knowingly).
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import time
from collections.abc import Callable
from pathlib import Path

MAX_SEED = 2**31 - 1
"""Largest seed: seeds become 32-bit PRNG keys (lanes add their index to the first seed)."""

MEMORY_SHARE = 0.8
"""A run may use at most this share of the memory available when it starts."""

LONG_RUN_S = 6 * 3600.0
"""A run estimated to take longer than this (seconds) is refused unless ``--accept-long-run``."""

INCOMPLETE = "INCOMPLETE"
"""Marker file of an output folder whose run has not finished writing."""


def prog_name(script: str) -> str:
    """The command's name for its usage and messages.

    ``jaxuam-train`` / ``jaxuam-sweep`` when run as the installed command, else ``script``
    (``train.py``, ``sweep_capacity.py``).
    """
    name = Path(sys.argv[0]).name
    return name if name.startswith("jaxuam-") else script


class InputError(Exception):
    """Bad input: one line for the user, exit status 2."""


def check_seed(seed: int, lanes: int = 1) -> None:
    """Refuse a seed (and ``lanes - 1`` after it) outside ``[0, MAX_SEED]``."""
    if not 0 <= seed <= MAX_SEED - (lanes - 1):
        raise InputError(f"--seed must be in [0, {MAX_SEED - (lanes - 1)}], got {seed}")


def available_memory_bytes() -> int:
    """Physical memory available now (Linux ``MemAvailable``), bytes; a large number elsewhere."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 1 << 62


def format_duration(seconds: float) -> str:
    """``42 s``, ``3.5 min``, ``7.2 h`` or ``3.1 days``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.1f} min"
    if seconds < 2 * 86400:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"


def check_fits(what: str, need_bytes: float, seconds: float, accept_long: bool) -> None:
    """Refuse a run that cannot fit in memory, or that would run longer than ``LONG_RUN_S``.

    ``need_bytes`` and ``seconds`` are estimates from the run's shapes; the message gives them.
    """
    have = available_memory_bytes()
    if need_bytes > MEMORY_SHARE * have:
        raise InputError(
            f"{what} needs about {need_bytes / 2**30:,.1f} GiB of memory but {have / 2**30:.1f} GiB "
            "is available; make it smaller"
        )
    if not math.isfinite(seconds) or (seconds > LONG_RUN_S and not accept_long):
        raise InputError(
            f"{what} would run for about {format_duration(seconds)} on this machine (more than "
            f"{format_duration(LONG_RUN_S)}); make it smaller, or pass --accept-long-run"
        )


class OutputFolder:
    """An output folder that holds the files of exactly one run.

    ``claim`` refuses a folder that already holds files unless ``overwrite`` (it is then emptied
    of every file a run writes, ``names``, sub-folders included) or ``resume``; it proves the
    folder writable and writes the ``INCOMPLETE`` marker. ``finish`` removes the marker once every
    file is written. ``names`` are paths relative to the folder (``last/policy.json``).
    """

    def __init__(self, path: Path, names: tuple[str, ...]):
        self.path, self.names = Path(path), names
        self.claimed = False
        self.created = False  # the claim made the folder
        self.cleared: list[str] = []  # files of an earlier run that --overwrite removed

    def claim(self, overwrite: bool = False, resume: bool = False, hint: str = "") -> None:
        """Check, clear (``overwrite``) and mark the folder; ``InputError`` when it cannot be used.

        ``hint`` ends the refusal's message (e.g. how to continue the run instead).
        """
        if self.path.exists() and not self.path.is_dir():
            raise InputError(f"cannot write to output folder {self.path}: it is a file")
        held = self.written()
        if held and not (overwrite or resume):
            shown = ", ".join(held[:3]) + (", ..." if len(held) > 3 else "")
            raise InputError(f"{self.path} already holds a run ({shown}); pass --overwrite to "
                             f"replace it{hint}")
        try:
            self.created = not self.path.exists()
            self.path.mkdir(parents=True, exist_ok=True)
            if overwrite and not resume:
                self._remove(held)
                self.cleared = [n for n in held if n != INCOMPLETE]
            (self.path / INCOMPLETE).write_text(
                f"a run started here at {time.strftime('%Y-%m-%d %H:%M:%S')} has not finished "
                "writing; the files beside this one belong to it\n"
            )
            self.claimed = True
        except OSError as err:
            reason = err.strerror or err
            raise InputError(f"cannot write to output folder {self.path}: {reason}") from err

    def written(self) -> list[str]:
        """The run files (and the marker) present in the folder now."""
        if not self.path.is_dir():
            return []
        return sorted(n for n in (*self.names, INCOMPLETE) if (self.path / n).is_file())

    def finish(self) -> None:
        """Every file of the run is written: remove the marker."""
        (self.path / INCOMPLETE).unlink(missing_ok=True)

    def abandon(self) -> None:
        """Put the folder back as the claim found it, less what ``overwrite`` removed.

        Removes every run file and the marker, the sub-folders they leave empty, and the folder
        itself when the claim made it and nothing else is in it.
        """
        if not self.claimed:
            return
        self._remove(self.written())
        if self.created and self.path.is_dir() and not any(self.path.iterdir()):
            self.path.rmdir()
        self.claimed = False

    def interrupted(self) -> str:
        """What an interrupted run left, for its message.

        A run that had written nothing yet is abandoned first, so the folder is as the message says.
        """
        if self.claimed and self.written() == [INCOMPLETE]:
            self.abandon()
        return self.kept()

    def kept(self) -> str:
        """What the folder holds of this run, in words."""
        files = [n for n in self.written() if n != INCOMPLETE] if self.claimed else []
        if not files:
            removed = " (--overwrite had removed the run it held)" if self.cleared else ""
            return f"nothing was written to {self.path}{removed}"
        return (f"{self.path} is marked {INCOMPLETE} and holds {', '.join(files)}; pass "
                "--overwrite to replace it")

    def _remove(self, names: list[str]) -> None:
        """Delete run files ``names`` and the sub-folders of ``names`` they leave empty."""
        for name in names:
            (self.path / name).unlink(missing_ok=True)
        for sub in sorted({Path(n).parent for n in self.names if Path(n).parent != Path(".")},
                          key=lambda p: -len(p.parts)):
            folder = self.path / sub
            if folder.is_dir() and not any(folder.iterdir()):
                folder.rmdir()


ERASE_TO_END = "\033[K"
"""Terminal control sequence: erase from the cursor to the end of the line."""


class Progress:
    """Progress on stderr: a redrawn line on a terminal, else a plain line every ``every_s`` s.

    ``update(done, total, text)`` reports ``done`` of ``total`` units of the current ``phase``;
    the line adds the elapsed time and, once something is done, the time left (from the rate of
    the current phase).
    """

    def __init__(self, enabled: bool, every_s: float = 5.0, stream=None):
        self.enabled, self.every_s = enabled, every_s
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty()
        self.t0 = time.perf_counter()
        self.last_line = -math.inf
        self.drawn = False
        self.phase_name = ""
        self.phase_t0 = self.t0

    def phase(self, name: str) -> None:
        """Start a new phase: its name is shown at once, and its first update too."""
        self.phase_name = name
        self.last_line = -math.inf
        self.phase_t0 = time.perf_counter()
        if self.enabled:
            line = f"{name}  {format_duration(time.perf_counter() - self.t0)} elapsed"
            if self.tty:
                self._draw(line)
            else:
                self.stream.write(line + "\n")
            self.stream.flush()

    def update(self, done: float, total: float, text: str = "") -> None:
        """Show progress of the current phase."""
        if not self.enabled:
            return
        now = time.perf_counter()
        elapsed, in_phase = now - self.t0, now - self.phase_t0
        left = (f"  {format_duration(in_phase / done * (total - done))} left"
                if 0 < done < total else "")
        line = f"{self.phase_name}: {text}  {format_duration(elapsed)} elapsed{left}"
        if self.tty:
            self._draw(line)
        elif now - self.last_line >= self.every_s:
            self.stream.write(line + "\n")
            self.last_line = now
        self.stream.flush()

    def _draw(self, line: str) -> None:
        """Redraw the terminal line: ``line`` cut to the terminal's width, the rest erased."""
        width = shutil.get_terminal_size((100, 24)).columns - 1
        self.stream.write("\r" + line[:width] + ERASE_TO_END)
        self.drawn = True

    def close(self) -> None:
        """End a redrawn line."""
        if self.enabled and self.tty and self.drawn:
            self.stream.write("\n")
            self.stream.flush()
            self.drawn = False


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows ``(default: X)`` once, and not at all for flags and ``None`` defaults."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if "%(default)" in text or default is None or default is False or default == argparse.SUPPRESS:
            return text
        return super()._get_help_string(action)


def main_wrapper(prog: str, run: Callable[[], int],
                 on_interrupt: Callable[[], str] | None = None) -> int:
    """Run ``run()``; bad input becomes one line and exit status 2, Ctrl-C exit status 130."""
    try:
        return run()
    except InputError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        kept = on_interrupt() if on_interrupt is not None else "nothing was written"
        print(f"\n{prog}: interrupted; {kept}", file=sys.stderr)
        return 130

