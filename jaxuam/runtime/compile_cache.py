"""The commands' persistent compilation cache: a second run of the same command does not compile again.

JAX's persistent compilation cache keeps every compiled program in a folder, keyed by the
program, the compiler options, the jax version and the devices; a later process that compiles the
same program loads it instead. The commands (``train.py``, ``sweep_capacity.py``, the replay) turn
it on by default in the user's cache folder (``default_dir``); ``--no-compile-cache`` or
``JAXUAM_COMPILE_CACHE=off`` turns it off, ``JAXUAM_COMPILE_CACHE=/some/folder`` moves it.

Several processes may share the folder: an entry is written by one process at a time in a multi-
process run (JAX writes from process 0 only), each entry is one file per key, and an entry that is
damaged (say, read while another process was still writing it) fails its compression checksum;
JAX then warns and compiles the program again. Programs that call back into Python from inside
(``jax.debug.callback``) are never cached; the sweep reports its progress between its programs
for that reason (``jaxuam.sweep.run``).

The module also quietens XLA's C++ log (``quiet_xla_log``): its "Very slow compile? If you want to
file a bug..." message reads as a crash; ``TF_CPP_MIN_LOG_LEVEL`` set by the user wins. XLA reads
the level once, when jax is imported (and jax itself sets it to 1 unless it is set), so the
package calls it on import, before anything imports jax (``jaxuam/__init__.py``).
"""

from __future__ import annotations

import os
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
    or ``jax.config``) is kept. A folder that cannot be created leaves the cache off with
    one line on stderr: the run goes on, compiling as before.
    """
    path = cache_dir(disabled)
    if path is None:
        return None
    import jax

    configured = jax.config.jax_compilation_cache_dir  # JAX_COMPILATION_CACHE_DIR or set by code
    if configured:
        return Path(configured)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        import sys

        print(f"compilation cache off: cannot create {path} ({err.strerror})", file=sys.stderr)
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_S)
    return path


def help_text() -> str:
    """``NO_CACHE_HELP`` with the default folder."""
    return NO_CACHE_HELP.replace("{dir}", str(default_dir()))


def quiet_xla_log() -> None:
    """Hide XLA's C++ log below FATAL unless the user set ``TF_CPP_MIN_LOG_LEVEL``.

    Has an effect only before jax is imported (``jaxuam/__init__.py`` calls it). Errors that
    matter reach Python as exceptions.
    """
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
