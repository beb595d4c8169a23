"""An output folder that holds the files of exactly one run, marked while it is being written.

``OutputFolder.claim`` refuses an existing run unless told to overwrite (or resume), clears it,
and marks the folder ``INCOMPLETE`` until every file of the run is written, so a folder never
mixes two runs' files and an interrupted one says so.
"""

from __future__ import annotations

import time
from pathlib import Path

from jaxuam.errors import UserError

INCOMPLETE = "INCOMPLETE"
"""Marker file of an output folder whose run has not finished writing."""


class FolderError(UserError, ValueError):
    """An output folder that cannot be used: a file, another run's folder, or not writable."""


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
        """Check, clear (``overwrite``) and mark the folder; ``FolderError`` when it cannot be used.

        ``hint`` ends the refusal's message (e.g. how to continue the run instead).
        """
        if self.path.exists() and not self.path.is_dir():
            raise FolderError(f"cannot write to output folder {self.path}: it is a file")
        held = self.written()
        if held and not (overwrite or resume):
            shown = ", ".join(held[:3]) + (", ..." if len(held) > 3 else "")
            raise FolderError(f"{self.path} already holds a run ({shown}); pass --overwrite to "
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
            raise FolderError(f"cannot write to output folder {self.path}: {reason}") from err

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
