"""Reading and validating parameters: the plugins' at scene load, the crowd layer's before
its first frame.

Every parameter is checked when it is read; the error names the parameter, its value and the
allowed range, and an unknown parameter name (a typo) is an error instead of being ignored.
:data:`LIMITS` holds the range of every parameter that more than one reader takes, so that a
value the crowd accepts is one the engine accepts too. ``Params`` reads a ``mi.Properties`` or
any mapping with ``get``/``in``/``keys`` (the crowd passes its configuration as a dict).
"""
from __future__ import annotations

import math
from typing import Any

#: most point lights one emitter category may be turned into (area or environment samples)
MAX_SAMPLES = 1 << 26

#: (lowest, highest) allowed value of the parameters shared by several plugins and the crowd
#: layer; None: unbounded on that side
LIMITS: dict[str, tuple[Any, Any]] = {
    "area_samples": (1, MAX_SAMPLES),
    "env_samples": (1, MAX_SAMPLES),
    "seed": (0, 2**32 - 1),
    "vpls": (0, 1 << 24),
    "vpl_max_depth": (1, 64),
    "max_cut": (1, 16384),
    "threshold": (0.0, None),
    "clamp": (0.0, 1.0),
}


class Params:
    """Typed, range-checked access to a ``mi.Properties`` for one plugin."""

    def __init__(self, props, plugin: str):
        self.props = props
        self.plugin = plugin
        self.known: set[str] = set()

    def _raw(self, name: str, default: Any) -> Any:
        self.known.add(name)
        return self.props.get(name, default) if name in self.props else default

    def _fail(self, name: str, value: Any, allowed: str) -> None:
        raise ValueError(f"{self.plugin}: parameter '{name}' = {value!r} is invalid; "
                         f"allowed: {allowed}")

    def int(self, name: str, default: int, lo: int | None = None, hi: int | None = None) -> int:
        """The integer parameter ``name`` in [lo, hi] (by default its :data:`LIMITS`)."""
        lo, hi = _limits(name, lo, hi)
        v = self._raw(name, default)
        if isinstance(v, bool) or not isinstance(v, int):
            if isinstance(v, float) and v.is_integer():
                v = int(v)
            else:
                self._fail(name, v, "an integer")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            self._fail(name, v, _range(lo, hi))
        return v

    def float(self, name: str, default: float, lo: float | None = None,
              hi: float | None = None, lo_open: bool = False) -> float:
        """The number parameter ``name`` in [lo, hi] (by default its :data:`LIMITS`)."""
        lo, hi = _limits(name, lo, hi)
        v = self._raw(name, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self._fail(name, v, "a number")
        v = float(v)
        if not math.isfinite(v) or (lo is not None and (v < lo or (lo_open and v == lo))) \
                or (hi is not None and v > hi):
            self._fail(name, v, _range(lo, hi, lo_open))
        return v

    def bool(self, name: str, default: bool) -> bool:
        v = self._raw(name, default)
        if not isinstance(v, bool):
            self._fail(name, v, "true or false")
        return v

    def choice(self, name: str, default: str, choices: tuple[str, ...]) -> str:
        v = self._raw(name, default)
        if v not in choices:
            self._fail(name, v, " | ".join(choices))
        return v

    def string(self, name: str, default: str) -> str:
        v = self._raw(name, default)
        if not isinstance(v, str):
            self._fail(name, v, "a string")
        return v

    def check_unknown(self) -> None:
        unknown = sorted(set(self.props.keys()) - self.known - {"type", "id"})
        if unknown:
            raise ValueError(f"{self.plugin}: unknown parameter(s) {', '.join(unknown)}; "
                             f"known: {', '.join(sorted(self.known))}")


def _limits(name, lo, hi):
    if lo is None and hi is None:
        return LIMITS.get(name, (None, None))
    return lo, hi


def _range(lo, hi, lo_open=False) -> str:
    if lo is not None and hi is not None:
        return f"{'(' if lo_open else '['}{lo}, {hi}]"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {lo}"
    return f"<= {hi}"


def check_hide_emitters(props, plugin: str) -> None:
    """Mitsuba's integrator constructor reads ``hide_emitters`` itself and fails with a bare
    type error on a non-boolean; this names the parameter first."""
    if "hide_emitters" in props and not isinstance(props.get("hide_emitters"), bool):
        raise ValueError(f"{plugin}: parameter 'hide_emitters' = "
                         f"{props.get('hide_emitters')!r} is invalid; allowed: true or false")
