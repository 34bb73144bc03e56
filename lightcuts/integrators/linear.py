"""Exhaustive sums over light groups: the linear baseline (thesis A.5), and the
VPL clamping pass that every integrator with VPLs shares (thesis §4.1.4).

One symbolic loop per light group: each lane (shading point) visits every light of the group,
computes M·G·I and traces a shadow ray when it is positive. Memory is that of the lanes, not
of lanes × lights.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from lightcuts.lights.light_set import LightSet
from lightcuts.lights.evaluate import Attenuation, clamp_excess, sample_light, unshadowed
from lightcuts.lights.visibility import ShadowRays


def sum_group(shadow: ShadowRays, si, bsdf, group, active, L, rays, atten: Attenuation,
              clamp_total=None, clamp: float = 0.0):
    """Adds Σ M·G·V·I over ``group`` to ``L`` (V by ``shadow``). With ``clamp_total``,
    subtracts instead each light's excess over ``clamp × clamp_total`` (only lights with an
    excess trace a ray)."""
    ctx = mi.BSDFContext()
    n = len(group)

    def cond(i, L, rays):
        return active & (i < n)

    def body(i, L, rays):
        m = active & (i < n)
        s = sample_light(group, i, si, m, atten)
        c = unshadowed(bsdf, ctx, si, s, m)
        if clamp_total is not None:
            c = -clamp_excess(c, clamp_total, clamp)
        trace = m & dr.any(c != 0)
        L[trace] = L + shadow.apply(c, shadow(s.ray, trace))
        rays[trace] = rays + 1
        return i + 1, L, rays

    i = dr.zeros(mi.UInt32, dr.width(active))
    _, L, rays = dr.while_loop((i, L, rays), cond, body, label=f"sum_{group.kind.label}")
    return L, rays


def clamp_vpls(shadow: ShadowRays, si, bsdf, lights: LightSet, active, L, rays, atten,
               clamp: float):
    """VPL clamping against the lane's total ``L`` (a no-op without VPLs or with clamp 0)."""
    total = mi.Color3f(L)  # every VPL group is clamped against the same, unclamped total
    for group in (g for k, g in lights.groups.items() if k.is_vpl and clamp > 0):
        L, rays = sum_group(shadow, si, bsdf, group, active, L, rays, atten,
                            clamp_total=total, clamp=clamp)
    return dr.maximum(L, 0.0), rays


def linear(shadow: ShadowRays, si, bsdf, lights: LightSet, active, atten: Attenuation,
           clamp: float):
    """The exact sum over every light (then VPL clamping); V by ``shadow``."""
    L, rays = mi.Color3f(0.0), mi.Float(0.0)
    for group in lights.groups.values():
        L, rays = sum_group(shadow, si, bsdf, group, active, L, rays, atten)
    return clamp_vpls(shadow, si, bsdf, lights, active, L, rays, atten, clamp)
