"""A render error's first line says what is wrong, also through a bare ``mi.render``.

``mi.render`` runs ``Integrator.render`` inside Dr.Jit's custom differentiable operation
(``dr.custom(_RenderOp, ...)``), and ``dr.custom`` re-raises *any* exception from it as
``RuntimeError: drjit.custom(<mitsuba.python.util._RenderOp>): error while performing a
custom differentiable operation. (see above).`` — the plugin's own message (an unsupported
BSDF or emitter, a threshold map of the wrong size) survives only as the chained
``__cause__``, printed above the wrapper in a script's traceback and in Jupyter's. Nothing of
ours runs between ``mi.render`` and ``dr.custom``, so the error cannot be raised before the
wrap; instead :func:`reported` logs it (logger ``lightcuts``, level ERROR: one line on
stderr when logging is not configured, the cell's stderr in Jupyter) as it leaves the
integrator, which is before Python or IPython print the traceback.

:func:`lightcuts.render` and friends (lightcuts/scene.py) re-raise the plugin's own exception
instead, so they silence the log with :func:`unwrapping`: the user reads the message once.
"""
from __future__ import annotations

import contextlib
import contextvars
import functools
import logging

log = logging.getLogger("lightcuts")

_unwrapping = contextvars.ContextVar("lightcuts_unwrapping", default=False)


def reported(render):
    """Decorates an integrator's ``render(self, ...)``: an exception leaving it is logged as
    ``<plugin>: <Type>: <message>`` (once, however many decorated renders it crosses), then
    propagates unchanged."""
    @functools.wraps(render)
    def wrapper(self, *args, **kwargs):
        __tracebackhide__ = True  # noqa: F841  (IPython and pytest leave this frame out)
        try:
            return render(self, *args, **kwargs)
        except Exception as e:
            if not _unwrapping.get() and not getattr(e, "_lightcuts_reported", False):
                e._lightcuts_reported = True
                log.error("%s", message(getattr(self, "PLUGIN", type(self).__name__), e))
            raise
    return wrapper


def message(plugin: str, e: BaseException) -> str:
    """``<plugin>: <Type>: <message>``, like the last line of a traceback."""
    text = str(e)
    if text.startswith(f"{plugin}: "):  # the plugin already named itself
        text = text[len(plugin) + 2:]
    return f"{plugin}: {type(e).__name__}: {text}"


@contextlib.contextmanager
def unwrapping():
    """Within the block, :func:`reported` does not log: the caller re-raises the plugin's
    own exception itself."""
    token = _unwrapping.set(True)
    try:
        yield
    finally:
        _unwrapping.reset(token)
