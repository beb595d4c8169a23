"""The commands' persistent compilation cache: a second run of the same command does not compile again.

JAX's persistent compilation cache keeps every compiled program in a folder, keyed by the
program, the compiler options, the jax version and the devices; a later process that compiles the
same program loads it instead. The commands (``train.py``, ``sweep_capacity.py``, the replay) turn
it on by default in the user's cache folder (``default_dir``); ``--no-compile-cache`` or
``JAXUAM_COMPILE_CACHE=off`` turns it off, ``JAXUAM_COMPILE_CACHE=/some/folder`` moves it.

Several processes may share the folder: an entry is written by one process at a time in a multi-
process run (JAX writes from process 0 only) and each entry is one file per key. JAX writes an
entry in place, and never writes again a key it finds: an entry that a kill left empty or cut
short, or that was damaged or made unreadable since, would warn on every later run and never be
rewritten. So ``enable`` checks the entries it has not seen whole before (``check_entries``:
each must read and decompress) and removes the others, and JAX compiles those programs again.
The folder is created owner-only; one another user owns, or that others may write, is not used
(``folder_problem``: JAX loads compiled code from it), and neither is one that cannot be
written; either is one line on stderr and the run goes on without the cache.

Programs that call back into Python from inside
(``jax.debug.callback``) are never cached; the sweep reports its progress between its programs
for that reason (``jaxuam.sweep.run``).

The module also quietens XLA's C++ log (``quiet_xla_log``): its "Very slow compile? If you want to
file a bug..." message reads as a crash; ``TF_CPP_MIN_LOG_LEVEL`` set by the user wins. XLA reads
the level once, when jax is imported (and jax itself sets it to 1 unless it is set), so the
package calls it on import, before anything imports jax (``jaxuam/__init__.py``).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

CACHE_ENV = "JAXUAM_COMPILE_CACHE"
"""Environment variable: a folder for the cache, or one of ``OFF_VALUES`` to turn it off."""

OFF_VALUES = ("0", "off", "no", "false", "none")
"""Values of ``CACHE_ENV`` that turn the cache off (any case)."""

MIN_COMPILE_S = 1.0
"""Programs that compiled faster than this (seconds) are not written (JAX's default)."""

NO_CACHE_HELP = (f"do not use the persistent compilation cache (default: on, in {'{dir}'}; "
                 f"{CACHE_ENV}=off does the same, {CACHE_ENV}=FOLDER moves it)")
"""The commands' ``--no-compile-cache`` help; ``{dir}`` is filled with ``default_dir()``."""


CHECKED_FILE = "checked-entries.json"
"""In the cache folder: the entries ``check_entries`` found whole, by name, with size and mtime."""

ENTRY_SUFFIX = "-cache"
"""The file suffix of JAX's own entries (``jax._src.lru_cache``)."""


def default_dir() -> Path:
    """``$XDG_CACHE_HOME/jaxuam/xla``, else ``~/.cache/jaxuam/xla``."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "jaxuam" / "xla"


def cache_dir(disabled: bool = False) -> Path | None:
    """The folder the cache uses, or ``None`` when it is off (``disabled`` or ``CACHE_ENV``)."""
    value = os.environ.get(CACHE_ENV, "").strip()
    if disabled or value.lower() in OFF_VALUES:
        return None
    return Path(value).expanduser() if value else default_dir()


def enable(disabled: bool = False) -> Path | None:
    """Turn the persistent cache on (unless off); returns its folder or ``None``.

    Call before the first compilation. A folder JAX was already given (``JAX_COMPILATION_CACHE_DIR``
    or ``jax.config``) is kept. A folder that cannot be used (``folder_problem``) leaves the cache
    off with one line on stderr: the run goes on, compiling as before. Damaged entries are
    removed first (``check_entries``).
    """
    path = cache_dir(disabled)
    if path is None:
        return None
    import jax

    configured = jax.config.jax_compilation_cache_dir  # JAX_COMPILATION_CACHE_DIR or set by code
    if configured:
        return Path(configured)
    problem = folder_problem(path)
    if problem is not None:
        print(f"compilation cache off: {problem}", file=sys.stderr)
        return None
    check_entries(path)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_S)
    return path


def folder_problem(path: Path) -> str | None:
    """Why ``path`` cannot hold compiled programs, or ``None``; creates it owner-only if absent.

    Refused: a file, a folder that cannot be created or written, one another user owns, one
    others may write (a group other than the user's own, or anyone).
    """
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
    except FileExistsError:
        return f"{path} is a file, not a folder"
    except OSError as err:
        return f"cannot create {path} ({err.strerror})"
    try:
        st = path.stat()
    except OSError as err:
        return f"cannot read {path} ({err.strerror})"
    if hasattr(os, "getuid"):  # POSIX owners and modes (elsewhere the user's own folder is taken)
        if st.st_uid != os.getuid():
            return (f"{path} belongs to another user; give a folder of your own "
                    f"({CACHE_ENV}=FOLDER)")
        if st.st_mode & 0o002 or (st.st_mode & 0o020 and st.st_gid != os.getgid()):
            return f"{path} may be written by other users (chmod go-w {path})"
    if not os.access(path, os.W_OK | os.X_OK):
        return f"{path} is not writable"
    return None


def check_entries(path: Path) -> list[str]:
    """Remove JAX's entries in ``path`` that do not read and decompress; returns their names.

    Entries found whole before (``CHECKED_FILE``, by size and mtime) are not read again; an
    entry that cannot be removed is left (JAX then warns about it, and compiles).
    """
    try:  # JAX's own reader: zstandard where it is installed, else zlib
        from jax._src.compilation_cache import decompress_executable
    except ImportError:  # another JAX: entries are left to it
        return []
    record = path / CHECKED_FILE
    try:
        seen = json.loads(record.read_text())
        seen = seen if isinstance(seen, dict) else {}
    except (OSError, ValueError):
        seen = {}
    whole, removed = {}, []
    for entry in sorted(path.glob(f"*{ENTRY_SUFFIX}")):
        try:
            st = entry.stat()
            mark = [st.st_size, st.st_mtime_ns]
            if seen.get(entry.name) != mark:
                decompress_executable(entry.read_bytes())
            whole[entry.name] = mark
        except Exception:  # noqa: BLE001 - unreadable, or not what JAX wrote
            removed.append(entry.name)
            try:
                entry.unlink()
            except OSError:
                pass
    if whole != seen:
        try:
            tmp = record.with_suffix(".tmp")
            tmp.write_text(json.dumps(whole))
            os.replace(tmp, record)
        except OSError:
            pass
    return removed


def help_text() -> str:
    """``NO_CACHE_HELP`` with the default folder."""
    return NO_CACHE_HELP.replace("{dir}", str(default_dir()))


def quiet_xla_log() -> None:
    """Hide XLA's C++ log below FATAL unless the user set ``TF_CPP_MIN_LOG_LEVEL``.

    Has an effect only before jax is imported (``jaxuam/__init__.py`` calls it). Errors that
    matter reach Python as exceptions.
    """
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
