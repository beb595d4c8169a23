"""The two operations every registry of the project shares: add a named item, find one by name.

Controllers (``jaxuam.control``), stages (``jaxuam.airspace.stages``), observation layouts
(``jaxuam.layouts``) and the reference model's encoders are plain dicts from name to item; these
functions give them one rule for a taken name and one message for an unknown one.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TypeVar

T = TypeVar("T")


def add(registry: dict[str, T], name: str, item: T, kind: str) -> T:
    """Put ``item`` in ``registry`` as ``name``; ``ValueError`` if another item has the name.

    Registering the same item again (a module imported twice) is allowed.
    """
    if name in registry and registry[name] != item:
        raise ValueError(f"a {kind} named {name!r} is already registered")
    registry[name] = item
    return item


def find(registry: dict[str, T], name: str, kind: str, choices: Iterable[str] | None = None) -> T:
    """The item registered as ``name``; ``ValueError`` naming ``choices`` (default: every name)."""
    if name not in registry:
        known = ", ".join(choices if choices is not None else registry)
        raise ValueError(f"unknown {kind} {name!r}; choose one of {known}")
    return registry[name]
