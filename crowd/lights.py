"""Lights that move along keyframes (``light_paths``): an emitter of the scene, named by its id
(an area light also by its shape's id) or its index in the scene's emitters, placed at
positions ``(frame, x, y, z)`` interpolated as crowd/keyframes.py does. The position is the emitter's centre — a point light's position, a
spot light's origin, an area light's shape's bounding-box centre — and the emitter is
translated there from where the scene has it (an area light's shape moves with it, so it also
casts its shadow there). Environment and directional lights have no position and are refused.
:meth:`MovingLights.place` reports whether a light moved, so that the direct light set and its
tree are rebuilt only then; a frame stays a pure function of the config and the frame number
(a rebuild from the same positions gives the same light set).
"""
from __future__ import annotations

import numpy as np

from . import keyframes

_FORM = "frame, x, y, z"


def check(paths) -> tuple[tuple[str, tuple[tuple[float, ...], ...]], ...]:
    """``((emitter, keyframes), ...)`` checked, or a ValueError naming what is wrong."""
    try:
        out = tuple((str(name), keyframes.check(keys, 3, f"light_paths[{name!r}]", _FORM, 1))
                    for name, keys in paths)
    except (TypeError, ValueError) as e:
        if isinstance(e, ValueError) and str(e).startswith("crowd:"):
            raise
        raise ValueError(f"crowd: light_paths = {paths!r}; allowed: (emitter id or index, "
                         f"keyframes ({_FORM}; ...)) pairs") from None
    names = [n for n, _ in out]
    if len(set(names)) != len(names):
        raise ValueError(f"crowd: light_paths names an emitter twice: {names}")
    return out


def parse(text: str) -> tuple[str, tuple[tuple[float, ...], ...]]:
    """``"EMITTER:F,x,y,z;F,x,y,z"`` (the command line's form) as one light path."""
    name, sep, keys = text.partition(":")
    try:
        if not sep or not name:
            raise ValueError("crowd: light_paths: no 'EMITTER:' before the keyframes")
        return check([(name, keyframes.split(keys))])[0]
    except ValueError as e:
        raise ValueError(f"--light-path {text!r}: {e}; form: EMITTER:F,x,y,z;F,x,y,z") from None


def emitter_index(emitters, name: str, path: str) -> int:
    """The index of the emitter ``name`` in ``emitters``: its id, an area light's shape's id,
    else an index."""
    for ids in ([e.id() for e in emitters],
                [e.get_shape().id() if e.get_shape() is not None else "" for e in emitters]):
        if name in ids:
            return ids.index(name)
    if name.lstrip("-").isdigit() and 0 <= int(name) < len(emitters):
        return int(name)
    listed = ", ".join(f"{i}: {e.class_name()} {e.id()!r}" for i, e in enumerate(emitters))
    raise ValueError(f"crowd: light_paths: scene {path} has no emitter {name!r}; its emitters: "
                     f"{listed}")


class MovingLights:
    """The crowd scene's moving emitters (module doc)."""

    def __init__(self, params, moved: list):
        """``moved``: (emitter, its object id in the crowd scene, keyframes) triples."""
        self.params, self._lights = params, []
        for emitter, key, path in moved:
            shape = emitter.get_shape()
            if shape is not None:
                centre = np.array(shape.bbox().center(), np.float64).ravel()
                name = f"{key}.to_world" if f"{key}.to_world" in params else \
                    f"{key}.vertex_positions"
            elif f"{key}.position" in params:
                name = f"{key}.position"
                centre = np.array(params[name], np.float64).ravel()[:3]
            elif f"{key}.to_world" in params:
                name = f"{key}.to_world"
                centre = np.array(params[name].matrix, np.float64).reshape(4, 4)[:3, 3]
            else:
                raise ValueError(f"crowd: light_paths: emitter {emitter.id()!r} is a "
                                 f"{emitter.class_name()} without a position; allowed: area, "
                                 "point and spot lights")
            if name not in params:
                raise ValueError(f"crowd: light_paths: the shape of emitter {emitter.id()!r} "
                                 "cannot be moved (no to_world or vertex positions)")
            value = params[name]
            rest = np.array(value.matrix, np.float64).reshape(4, 4) \
                if hasattr(value, "matrix") else np.array(value, np.float64)
            self._lights.append((name, type(value), centre, rest, path))
        #: the lights' offsets from their rest positions as last placed
        self.offsets = [np.zeros(3) for _ in self._lights]
        #: how many placements moved a light (each one rebuilds the direct light set)
        self.moves = 0

    def __bool__(self) -> bool:
        return bool(self._lights)

    def place(self, frame: int) -> bool:
        """Places the lights for ``frame``; True if any of them moved."""
        moved = False
        for i, (name, kind, centre, rest, path) in enumerate(self._lights):
            offset = keyframes.at(path, frame) - centre
            if np.array_equal(offset, self.offsets[i]):
                continue
            moved, self.offsets[i] = True, offset
            if name.endswith("vertex_positions"):
                self.params[name] = kind((rest.reshape(-1, 3) + offset).astype(np.float32).ravel())
            elif name.endswith("to_world"):
                m = rest.copy()
                m[:3, 3] += offset
                self.params[name] = kind(m)
            else:
                self.params[name] = kind(*(centre + offset))
        if moved:
            self.params.update()
            self.moves += 1
        return moved
