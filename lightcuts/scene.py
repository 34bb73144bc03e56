"""Loading and rendering scenes with the errors a user can act on, and what a scene's rays
can hit.

Mitsuba wraps an exception raised inside a Python plugin into a ``RuntimeError`` that carries
the original traceback as text; these helpers re-raise the original ``ValueError`` /
``FileNotFoundError`` instead, so bad input reads as what it is. :func:`bsdfs` lists the
BSDFs of the shapes inside shapegroups too, which ``scene.shapes()`` does not reach.
"""
from __future__ import annotations

import os
import re

import mitsuba as mi

from lightcuts import errors

_WRAPPED = re.compile(r"^(ValueError|FileNotFoundError): (.*)$", re.MULTILINE)


def _unwrap(e: Exception) -> Exception:
    cause = e.__cause__ or e.__context__
    if isinstance(cause, (ValueError, FileNotFoundError)):
        return cause
    m = _WRAPPED.findall(str(e))
    if m:
        kind, message = m[-1]
        return (ValueError if kind == "ValueError" else FileNotFoundError)(message)
    return cause if isinstance(cause, Exception) else e


def load_file(path: str, *, optimize: bool = True, **params):
    """``mi.load_file`` with a FileNotFoundError for a missing file and the plugins' own
    ValueErrors for bad parameters. ``params`` are the XML ``$name`` substitutions;
    ``optimize=False`` keeps every shape as written (Mitsuba otherwise merges shapes that
    share a BSDF, and their ids are lost)."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"scene file not found: {path}")
    try:
        return _checked(mi.load_file(path, parallel=False, optimize=optimize,
                                     **{k: str(v) for k, v in params.items()}))
    except RuntimeError as e:
        raise _unwrap(e) from None


def load_dict(d: dict):
    """``mi.load_dict`` with the plugins' own ValueErrors."""
    try:
        return _checked(mi.load_dict(d, parallel=False))
    except RuntimeError as e:
        raise _unwrap(e) from None


def _checked(obj):
    """``obj``; a scene whose integrator would refuse it at render (``check_scene``: a
    medium) is refused here already."""
    check = getattr(obj.integrator(), "check_scene", None) if isinstance(obj, mi.Scene) \
        else None
    if check is not None:
        check(obj)
    return obj


def render(scene, **kwargs):
    """``mi.render`` with the integrator's own ValueErrors (e.g. an unsupported emitter),
    which it raises instead of logging them (lightcuts.errors)."""
    try:
        with errors.unwrapping():
            return mi.render(scene, **kwargs)
    except RuntimeError as e:
        raise _unwrap(e) from None


_COLLECTORS = {}


def children(obj) -> list:
    """The objects ``obj`` hands to ``traverse`` (its children)."""
    variant = mi.variant()
    if variant not in _COLLECTORS:  # derives from the variant's TraversalCallback
        class Children(mi.TraversalCallback):
            def __init__(self):
                mi.TraversalCallback.__init__(self)
                self.objects = []

            def put(self, name, value, flags, cpptype=None):
                if isinstance(value, mi.Object):
                    self.put_object(name, value, flags)

            def put_value(self, name, value, flags, cpptype=None):
                pass

            def put_object(self, name, child, flags):
                if child is not None:
                    self.objects.append(child)

        _COLLECTORS[variant] = Children
    cb = _COLLECTORS[variant]()
    obj.traverse(cb)
    return cb.objects


def hit_shapes(scene) -> list:
    """Every shape a ray can hit in ``scene``, in the scene's order. A hit on an ``instance``
    carries the instanced shape, which lives in a ``shapegroup``: ``scene.shapes()`` lists the
    instances but not the groups' shapes, so those are found through the scene's children.
    Scenes without instances skip that traversal (a Python call per child)."""
    shapes = list(scene.shapes())
    if any(s.class_name() == "Instance" for s in shapes):
        listed = shapes
        shapes = [s for s in shapes if s.class_name() != "Instance"]
        for group in children(scene):
            if isinstance(group, mi.Shape) and not any(group is s for s in listed):
                shapes += [s for s in children(group) if isinstance(s, mi.Shape)]
    return shapes


def bsdfs(scene) -> list:
    """Every BSDF a ray can hit in ``scene`` (those of :func:`hit_shapes`: an instance's own
    BSDF no hit carries), each once, in the scene's order."""
    shapes = hit_shapes(scene)
    out, seen = [], set()
    for b in (s.bsdf() for s in shapes):
        if b is not None and id(b) not in seen:
            seen.add(id(b))
            out.append(b)
    return out


def null_bsdfs(scene) -> bool:
    """Whether some BSDF of the scene has a null (pass-through) component (``null``, ``mask``,
    the RGB polarizers): only then do camera paths follow crossings and shadow rays step
    through them (:mod:`lightcuts.lights.visibility`)."""
    return any(mi.has_flag(b.flags(), mi.BSDFFlags.Null) for b in bsdfs(scene))
