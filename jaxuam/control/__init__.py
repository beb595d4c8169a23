"""Controllers: one protocol (``base.Controller``), one registry, one module per controller.

Importing this package imports every module in it, so each controller's ``register`` call runs:
adding a controller is one new file here (plus its test), and the sweep, evaluation, figures,
CLI help and tests find it in ``REGISTRY``.
"""

import importlib
import pkgutil

from jaxuam.control.base import (
    REGISTRY,
    Controller,
    Entry,
    Stateless,
    controller_names,
    make_controller,
    register,
    register_stateless,
)

for _module in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_module.name}")

__all__ = [
    "REGISTRY", "Controller", "Entry", "Stateless", "controller_names", "make_controller",
    "register", "register_stateless",
]
