"""A camera that moves along look-at keyframes: ``(frame, origin xyz, target xyz)``, origin and
target interpolated as crowd/keyframes.py does; the up vector is the scene camera's.
"""
from __future__ import annotations

import numpy as np

from . import keyframes

_FORM = "frame, ox, oy, oz, tx, ty, tz"


def check(path) -> tuple[tuple[float, ...], ...]:
    """The keyframes as tuples of 7 floats, or a ValueError naming what is wrong."""
    keys = keyframes.check(path, 6, "camera_path", _FORM)
    for k in keys:
        if k[1:4] == k[4:7]:
            raise ValueError(f"crowd: camera_path: keyframe {k} looks at its own origin; "
                             f"allowed: two or more keyframes ({_FORM}) at increasing frames "
                             ">= 0")
    return keys


def parse(text: str) -> tuple[tuple[float, ...], ...]:
    """``"F,ox,oy,oz,tx,ty,tz;F,..."`` (the command line's form)."""
    try:
        return check(keyframes.split(text))
    except ValueError as e:
        raise ValueError(f"--camera-path {text!r}: {e}") from None


def look_at(path, frame: int) -> tuple[np.ndarray, np.ndarray]:
    """(origin, target) at ``frame``."""
    key = keyframes.at(path, frame)
    return key[:3], key[3:]
