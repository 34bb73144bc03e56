"""Mitsuba plugins of the lightcuts package (installed as ``lightcuts.plugins``), and the one
registry of their names that the CLI, ``lightcuts compare`` and the docs test read.

The plugin classes derive from the current variant's Mitsuba types, so they are (re)defined by
:func:`register` after a variant is selected.
"""
from __future__ import annotations

import importlib

#: integrators over a point-light set (they share ``area_samples``, ``env_samples``, ``vpls``, …)
LIGHT_SET_INTEGRATORS = ("linear", "ward", "lightcuts", "stochastic_lightcuts")
#: every integrator plugin: the light-set ones and the light-tree path tracer
INTEGRATORS = LIGHT_SET_INTEGRATORS + ("light_tree_path",)
BSDFS = ("phong",)


def register() -> None:
    import mitsuba as mi

    for name in INTEGRATORS + BSDFS:
        module = importlib.import_module(f"{__name__}.{name}")
        module = importlib.reload(module)  # rebinds the classes to the current variant
        if name in BSDFS:
            mi.register_bsdf(name, module.create)
        else:
            mi.register_integrator(name, module.create)
