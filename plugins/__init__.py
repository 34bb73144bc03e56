"""Mitsuba plugins of the lightcuts package (installed as ``lightcuts.plugins``).

The plugin classes derive from the current variant's Mitsuba types, so they are (re)defined by
:func:`register` after a variant is selected.
"""
from __future__ import annotations

import importlib

_MODULES = ("linear", "lightcuts")


def register() -> None:
    import mitsuba as mi

    for name in _MODULES:
        module = importlib.import_module(f"{__name__}.{name}")
        module = importlib.reload(module)  # rebinds the classes to the current variant
        mi.register_integrator(name, module.create)
