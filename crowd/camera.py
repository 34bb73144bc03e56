"""A camera that moves along look-at keyframes: ``(frame, origin xyz, target xyz)``, origin and
target interpolated linearly between the keyframes around a frame and held before the first and
after the last. Keyframes are placed at frame numbers, not at fractions of the animation, so a
frame's camera does not depend on the number of frames (a resumed run may extend the
animation); the up vector is the scene camera's.
"""
from __future__ import annotations

import math

import numpy as np


def check(keyframes) -> tuple[tuple[float, ...], ...]:
    """The keyframes as tuples of 7 floats, or a ValueError naming what is wrong."""
    def fail(why):
        raise ValueError(f"crowd: camera_path: {why}; allowed: two or more keyframes "
                         "(frame, ox, oy, oz, tx, ty, tz) at increasing frames >= 0")

    try:
        keys = tuple(tuple(float(v) for v in k) for k in keyframes)
    except (TypeError, ValueError):
        fail(f"{keyframes!r} is not a list of numbers")
    if len(keys) < 2:
        fail(f"{len(keys)} keyframe(s)")
    for k in keys:
        if len(k) != 7 or not all(math.isfinite(v) for v in k):
            fail(f"keyframe {k} is not 7 finite numbers")
        if k[1:4] == k[4:7]:
            fail(f"keyframe {k} looks at its own origin")
    frames = [k[0] for k in keys]
    if frames[0] < 0 or any(b <= a for a, b in zip(frames, frames[1:])):
        fail(f"keyframe frames {frames}")
    return keys


def parse(text: str) -> tuple[tuple[float, ...], ...]:
    """``"F,ox,oy,oz,tx,ty,tz;F,..."`` (the command line's form)."""
    try:
        return check([[float(v) for v in key.split(",")] for key in text.split(";") if key])
    except ValueError as e:
        raise ValueError(f"--camera-path {text!r}: {e}") from None


def look_at(keyframes, frame: int) -> tuple[np.ndarray, np.ndarray]:
    """(origin, target) at ``frame``."""
    keys = np.asarray(keyframes, np.float64)
    t = np.clip(frame, keys[0, 0], keys[-1, 0])
    k = min(int(np.searchsorted(keys[:, 0], t, side="right")) - 1, len(keys) - 2)
    w = (t - keys[k, 0]) / (keys[k + 1, 0] - keys[k, 0])
    key = (1 - w) * keys[k] + w * keys[k + 1]
    return key[1:4], key[4:7]
