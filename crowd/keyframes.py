"""Keyframes at frame numbers, ``(frame, v1, ..., vk)``, interpolated linearly between the two
around a frame and held before the first and after the last: the camera's and the lights'
paths (crowd/camera.py, crowd/lights.py). At frame numbers, not at fractions of the animation,
so that a frame does not depend on the number of frames (a resumed run may extend it).
"""
from __future__ import annotations

import math

import numpy as np


def check(keyframes, values: int, name: str, form: str, least: int = 2):
    """The keyframes as tuples of ``1 + values`` floats, or a ValueError naming ``name``."""
    def fail(why):
        raise ValueError(f"crowd: {name}: {why}; allowed: {'two' if least == 2 else 'one'} or "
                         f"more keyframes ({form}) at increasing frames >= 0")

    try:
        keys = tuple(tuple(float(v) for v in k) for k in keyframes)
    except (TypeError, ValueError):
        fail(f"{keyframes!r} is not a list of numbers")
    if len(keys) < least:
        fail(f"{len(keys)} keyframe(s)")
    for k in keys:
        if len(k) != 1 + values or not all(math.isfinite(v) for v in k):
            fail(f"keyframe {k} is not {1 + values} finite numbers")
    frames = [k[0] for k in keys]
    if frames[0] < 0 or any(b <= a for a, b in zip(frames, frames[1:])):
        fail(f"keyframe frames {frames}")
    return keys


def split(text: str) -> list[list[float]]:
    """``"F,v,...;F,v,..."`` (the command line's form) as lists of numbers."""
    return [[float(v) for v in key.split(",")] for key in text.split(";") if key.strip()]


def at(keyframes, frame: int) -> np.ndarray:
    """The values (without the frame number) at ``frame``."""
    keys = np.asarray(keyframes, np.float64)
    if len(keys) == 1:
        return keys[0, 1:]
    t = np.clip(frame, keys[0, 0], keys[-1, 0])
    k = min(int(np.searchsorted(keys[:, 0], t, side="right")) - 1, len(keys) - 2)
    w = (t - keys[k, 0]) / (keys[k + 1, 0] - keys[k, 0])
    return ((1 - w) * keys[k] + w * keys[k + 1])[1:]
