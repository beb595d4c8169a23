"""The errors that are the user's input, not a bug: each reads as one line, exit status 2.

The lowest module of the house beside ``config``: any layer may raise them, and the commands'
``jaxuam.runtime.cli.main_wrapper`` catches ``UserError`` whole. Each layer's own kind (a map, an
output folder, a run folder, a cluster) subclasses ``UserError`` where it is defined.
"""

from __future__ import annotations


class UserError(Exception):
    """Input the library cannot use: its message is one line (or one per problem) for the user."""


class InputError(UserError):
    """Bad input in a command's own terms (a flag or a combination of flags)."""


class TooLargeError(UserError, ValueError):
    """A run that would not fit in memory, or would run longer than the commands allow."""
