"""Conservative error bounds of light clusters (thesis ch. 3–4.1 "Error bound", thesis 4.1.3.1).

``L^bound_C = M^bound · G^bound · V^bound · I_C`` with ``V^bound = 1``. This module holds the
geometric part, per light kind, and the box-cosine machinery (Fig. 22–24) that the material
bounds (:mod:`lightcuts.materials.bounds`) reuse:

- :func:`box_cos_bound` bounds the cosine between an axis and every vector from the origin to a
  point of an axis-aligned box: rotate so that the axis is +z (Arvo's method for the box), then
  ``cos θ ≤ z⁺ / sqrt(min x² + min y² + z⁺²)`` if ``z⁺ = max z ≥ 0``, else
  ``z⁺ / sqrt(max x² + max y² + z⁺²)``.
- :func:`widen` turns the bound for a single axis into one for a cone of axes.

All functions are Dr.Jit code, evaluated per lane inside the refinement kernel. They return
``+inf`` rather than NaN when the shading point is inside a cluster's box (``d_min = 0``):
such a cluster must be refined.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from lightcuts.lights.light_set import Kind
from lightcuts.lights.evaluate import INVERSE_SQUARE


def dist2_to_box(x, bmin, bmax):
    """Squared distance from ``x`` to the box (0 inside)."""
    d = dr.maximum(dr.maximum(bmin - x, x - bmax), 0.0)
    return dr.squared_norm(d)


#: Squared distance (2^-100, a normal float) under which a box counts as containing the origin.
#: Below it the squares are subnormal, and Dr.Jit flushes subnormals to zero in some kernel
#: launches (those nanothread's pool runs) and not in others (single-block launches, run inline
#: on the calling thread): a flat cluster seen from inside it, about an axis with a cos(π/2) =
#: 6e-17 residue, squares a ~1e-20 coordinate and got 0.27 with subnormals, 1 without, so frames
#: depended on the thread count (tests/test_determinism.py). Above it a subnormal term is below
#: half an ulp of the sum: both modes give the same bits.
NEAR_ORIGIN2 = 2.0 ** -100


def box_cos_bound(axis, bmin, bmax):
    """Upper bound of cos(axis, p) over every point p of the box (vectors from the origin).

    Tight, and never below the true maximum (a relative slack covers the rounding of the
    rotation); 1 when the box contains the origin or lies within 2^-50 of it (see
    :data:`NEAR_ORIGIN2`). ``axis`` may be a ``Frame3f`` around the
    axis, which a caller with a fixed axis (the shading normal) builds once."""
    frame = axis if isinstance(axis, mi.Frame3f) else mi.Frame3f(axis)
    c = 0.5 * (bmin + bmax)
    e = 0.5 * (bmax - bmin)
    cl = frame.to_local(mi.Vector3f(c))
    # Arvo: the local box's half-extent is |R|·e (R's rows are the frame's axes).
    el = mi.Vector3f(dr.dot(dr.abs(frame.s), e), dr.dot(dr.abs(frame.t), e),
                     dr.dot(dr.abs(frame.n), e))
    lo, hi = cl - el, cl + el
    zmax = hi.z
    min_x2 = dr.select((lo.x <= 0) & (hi.x >= 0), 0.0, dr.minimum(lo.x * lo.x, hi.x * hi.x))
    min_y2 = dr.select((lo.y <= 0) & (hi.y >= 0), 0.0, dr.minimum(lo.y * lo.y, hi.y * hi.y))
    max_x2 = dr.maximum(lo.x * lo.x, hi.x * hi.x)
    max_y2 = dr.maximum(lo.y * lo.y, hi.y * hi.y)
    z2 = zmax * zmax
    denom = dr.select(zmax >= 0, min_x2 + min_y2 + z2, max_x2 + max_y2 + z2)
    cos = dr.select(denom > NEAR_ORIGIN2, zmax * dr.rsqrt(denom), 1.0)
    # Slack for the rounding of the rotation; a bound must never be below the truth.
    cos = dr.select(cos >= 0, cos * (1.0 + 1e-5) + 1e-6, cos * (1.0 - 1e-5) + 1e-6)
    return dr.clip(cos, -1.0, 1.0)


def widen(cos_theta, cos_beta):
    """cos(max(θ − β, 0)): the bound for any axis within a cone of half-angle β around the
    axis that gave ``cos_theta``."""
    sin_theta = dr.safe_sqrt(1.0 - cos_theta * cos_theta)
    sin_beta = dr.safe_sqrt(1.0 - cos_beta * cos_beta)
    shifted = cos_theta * cos_beta + sin_theta * sin_beta
    return dr.select(cos_theta >= cos_beta, 1.0, dr.minimum(shifted, 1.0))


def spot_bound(cos_phi_bound, beam_max, cutoff_max):
    """Upper bound of Mitsuba's spot falloff over a cluster: the falloff decreases with the
    angle and grows with beam and cutoff angles, so use the smallest angle and the largest
    beam and cutoff of the cluster."""
    angle = dr.acos(dr.clip(cos_phi_bound, -1.0, 1.0))
    ramp = dr.clip((cutoff_max - angle) / dr.maximum(cutoff_max - beam_max, 1e-7), 0.0, 1.0)
    return dr.select(angle <= beam_max, 1.0, ramp)


def geometric_bound(kind: Kind, x, bmin, bmax, cone_axis=None, cone_cos=None,
                    beam_max=None, cutoff_max=None, atten=None):
    """G^bound of a cluster of ``kind`` lights seen from ``x`` (Walter et al. 2005 §4.1, thesis 4.1.3.1).

    Returns (G bound, direction box): the box of vectors from ``x`` towards the cluster's
    lights, which the material bound needs."""
    if kind == Kind.DIRECTIONAL:
        return mi.Float(1.0), (bmin, bmax)
    dmin, dmax = bmin - x, bmax - x
    d2 = dist2_to_box(x, bmin, bmax)
    # Every attenuation decreases with d, so d_min gives the bound.
    inv = (atten or INVERSE_SQUARE).for_kind(kind)(d2, dr.sqrt(d2))
    if kind == Kind.OMNI:
        return inv, (dmin, dmax)
    # Vectors from the lights to x: the box x − [bmin, bmax].
    cos_phi = widen(box_cos_bound(cone_axis, -dmax, -dmin), cone_cos)
    if kind.is_cosine_weighted:
        g = dr.select(cos_phi > 0, cos_phi * inv, 0.0)
    elif kind == Kind.ORIENTED:
        g = dr.select(cos_phi > 0, inv, 0.0)
    elif kind == Kind.SPOT:
        f = spot_bound(cos_phi, beam_max, cutoff_max)
        g = dr.select(f > 0, f * inv, 0.0)
    else:
        raise ValueError(kind)
    return g, (dmin, dmax)
