"""lightcuts: scalable many-light rendering (Walter et al. 2005) as Mitsuba 3 plugins.

``import lightcuts`` makes sure Dr.Jit finds a usable libLLVM, selects a Mitsuba variant
(``$LIGHTCUTS_VARIANT``, else the variant already set, else ``llvm_ad_rgb``) and registers the
plugins, so that ``mi.load_file`` understands ``<integrator type="linear">`` and friends.
Call :func:`set_variant` to switch variants afterwards (plugins are re-registered).
"""
from __future__ import annotations

import os

DEFAULT_VARIANT = "llvm_ad_rgb"

_variant = os.environ.get("LIGHTCUTS_VARIANT", "")
if not _variant.startswith("cuda"):
    from lightcuts import _llvm

    _llvm.configure()

import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402

__version__ = "0.1.0"


def set_variant(name: str | None = None) -> str:
    """Selects a Mitsuba variant (default: see module doc) and registers the plugins in it."""
    name = name or os.environ.get("LIGHTCUTS_VARIANT") or mi.variant() or DEFAULT_VARIANT
    if name.startswith("scalar"):
        raise ValueError(f"variant {name!r}: lightcuts needs a JIT variant (llvm_* or cuda_*)")
    if mi.variant() != name:
        mi.set_variant(name)
    from lightcuts import plugins

    plugins.register()
    return name


set_variant()

from lightcuts.scene import load_dict, load_file, render  # noqa: E402,F401
