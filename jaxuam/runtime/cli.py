"""What both command-line tools share: bad input as one line, progress, help, the exit status.

* ``InputError``: bad input in the CLI's own terms (a flag). ``main_wrapper`` prints it, and every
  ``jaxuam.errors.UserError`` the library raises for input it cannot use (a map, an output
  folder, a run folder, a run too large, a cluster that cannot be joined), as one line and exits
  with status 2.
* ``Progress``: a live line on a terminal; on a pipe or file one plain line every few seconds.
  The library takes it as its progress callback (``phase``, ``update``, ``close``).
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from jaxuam import config
from jaxuam.errors import InputError, UserError
from jaxuam.runtime import compile_cache
from jaxuam.runtime.sizing import LONG_RUN_S, format_duration


def prog_name(script: str) -> str:
    """The command's name for its usage and messages.

    ``jaxuam-train`` / ``jaxuam-sweep`` when run as the installed command, else ``script``
    (``train.py``, ``sweep_capacity.py``).
    """
    name = Path(sys.argv[0]).name
    return name if name.startswith("jaxuam-") else script


def path_arg(text: str) -> str:
    """An argparse ``type`` for a path flag: an empty one (``--out ""``) is refused.

    Left alone it would read as the flag not given and fall back to the default.
    """
    if not text.strip():
        raise argparse.ArgumentTypeError("expected a path, got an empty string")
    return text


def check_seed(seed: int, lanes: int = 1) -> None:
    """``--seed``: an ``InputError`` for a seed that ``jaxuam.config.check_seed`` refuses."""
    try:
        config.check_seed(seed, lanes)
    except ValueError as err:
        raise InputError(f"--{err}") from err


LONG_RUN_HELP = f"run even if estimated to take over {format_duration(LONG_RUN_S)}"
"""Help of both commands' ``--accept-long-run``."""

def add_compile_cache_flag(p: argparse.ArgumentParser) -> None:
    """``--no-compile-cache`` (``jaxuam.runtime.compile_cache``)."""
    p.add_argument("--no-compile-cache", action="store_true", help=compile_cache.help_text())


HEARTBEAT_S = 10.0
"""A progress line that has not changed for this long (seconds) is shown again."""

ERASE_TO_END = "\033[K"
"""Terminal control sequence: erase from the cursor to the end of the line."""


class Progress:
    """Progress on stderr: a redrawn line on a terminal, else a plain line every ``every_s`` s.

    ``update(done, total, text)`` reports ``done`` of ``total`` units of the current ``phase``;
    the line adds the elapsed time and, once something is done, the time left (from the rate of
    the current phase). A heartbeat thread shows the line again every ``heartbeat_s`` seconds
    with its elapsed time while nothing new is reported (a long compilation, a long slice), so a
    log file never goes silent for longer. ``close`` stops it.
    """

    def __init__(self, enabled: bool, every_s: float = 5.0, stream=None,
                 heartbeat_s: float = HEARTBEAT_S):
        self.enabled, self.every_s = enabled, every_s
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty()
        self.t0 = time.perf_counter()
        self.last_line = -math.inf  # the last line an update showed
        self.last_write = self.t0  # the last line anything showed
        self.drawn = False
        self.phase_name = ""
        self.phase_t0 = self.t0
        self.text = ""  # the current line without its times
        self.lock = threading.Lock()
        self.stopped = threading.Event()
        self.heart = None
        if enabled and heartbeat_s > 0:
            self.heart = threading.Thread(target=self._beat, args=(heartbeat_s,), daemon=True)
            self.heart.start()

    def phase(self, name: str) -> None:
        """Start a new phase: its name is shown at once, and its first update too."""
        with self.lock:
            self.phase_name, self.text = name, name
            self.last_line = -math.inf
            self.phase_t0 = time.perf_counter()
            if self.enabled:
                self._show(f"{name}  {format_duration(self.phase_t0 - self.t0)} elapsed", True,
                           self.phase_t0)
                self.last_line = -math.inf  # the phase's first update is shown too

    def update(self, done: float, total: float, text: str = "") -> None:
        """Show progress of the current phase."""
        if not self.enabled:
            return
        with self.lock:
            now = time.perf_counter()
            in_phase = now - self.phase_t0
            left = (f"  {format_duration(in_phase / done * (total - done))} left"
                    if 0 < done < total else "")
            self.text = f"{self.phase_name}: {text}"
            self._show(f"{self.text}  {format_duration(now - self.t0)} elapsed{left}",
                       now - self.last_line >= self.every_s, now)

    def _beat(self, every_s: float) -> None:
        """The heartbeat: the current line again, with its elapsed time, when it went quiet."""
        while not self.stopped.wait(min(every_s, 1.0)):
            with self.lock:
                now = time.perf_counter()
                if self.text and now - self.last_write >= every_s:
                    self._show(f"{self.text}  {format_duration(now - self.t0)} elapsed", True, now)

    def _show(self, line: str, due: bool, now: float) -> None:
        """Draw ``line`` on a terminal; write it as a new line elsewhere when ``due`` (at ``now``)."""
        if self.tty:
            self._draw(line)
        elif due:
            self.stream.write(line + "\n")
        else:
            return
        self.last_line = self.last_write = now
        self.stream.flush()

    def _draw(self, line: str) -> None:
        """Redraw the terminal line: ``line`` cut to the terminal's width, the rest erased."""
        width = shutil.get_terminal_size((100, 24)).columns - 1
        self.stream.write("\r" + line[:width] + ERASE_TO_END)
        self.drawn = True

    def close(self) -> None:
        """Stop the heartbeat; end a redrawn line."""
        self.stopped.set()
        if self.heart is not None:
            self.heart.join()
        with self.lock:
            if self.enabled and self.tty and self.drawn:
                self.stream.write("\n")
                self.stream.flush()
                self.drawn = False


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows ``(default: X)`` once, and not at all for flags and ``None`` defaults.

    A help that already says its default (``(default...``) gets no second one.
    """

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if ("%(default)" in text or "(default" in text or default is None or default is False
                or default == argparse.SUPPRESS):
            return text
        return super()._get_help_string(action)


def main_wrapper(prog: str, run: Callable[[], int],
                 on_interrupt: Callable[[], str] | None = None) -> int:
    """Run ``run()``; bad input becomes one line and exit status 2, Ctrl-C exit status 130."""
    try:
        return run()
    except UserError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        kept = on_interrupt() if on_interrupt is not None else "nothing was written"
        print(f"\n{prog}: interrupted; {kept}", file=sys.stderr)
        return 130

