"""The environment sampled continuously by Mitsuba, for estimators that need not turn it into
point lights.

A light set stands an ``envmap`` or ``constant`` emitter in with ``env_samples`` directional
lights (:mod:`lightcuts.lights.emitters`): right for Lightcuts, whose error bound needs
clusters of point lights, but a discretisation whose own error an unbiased estimator then
inherits — stochastic lightcuts on the 16,384 directions of a sky reaches a floor that more
samples per pixel do not lower. An estimator that only needs *samples* of the environment
draws them from the emitter itself: ``emitter.sample_direction`` importance-samples the map
(Mitsuba's hierarchical warp of the radiance), so ``f · L / pdf · V`` is an unbiased estimate of
the environment's direct light for the scene, not for a light set.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

#: Mitsuba classes of the emitters estimated here (the infinite, non-delta ones)
ENVIRONMENT_CLASSES = ("EnvironmentMapEmitter", "ConstantBackgroundEmitter")


def environment_emitter(scene: mi.Scene):
    """The scene's environment emitter (``envmap`` or ``constant``), or None."""
    found = [e for e in scene.emitters() if e.class_name() in ENVIRONMENT_CLASSES]
    if len(found) > 1:
        raise ValueError(f"the scene has {len(found)} environment emitters; Mitsuba renders "
                         "at most one")
    return found[0] if found else None


class EnvironmentSampler:
    """``rays`` importance-sampled directions of the environment per shading point. It keeps
    no reference to the scene or its emitter: an integrator is owned by its scene, and a
    reference back would keep the scene (and its shapes, which every later kernel traces
    through) alive after its last use."""

    def __init__(self, rays: int = 1):
        self.rays = int(rays)
        self.ctx = mi.BSDFContext()

    def estimate(self, scene, shadow, si, bsdf, sampler, active):
        """(the mean of ``rays`` estimates f·L/pdf·V per lane, shadow rays traced per lane)."""
        n = dr.width(active)
        emitter = environment_emitter(scene)
        if emitter is None:
            return dr.zeros(mi.Color3f, n), dr.zeros(mi.UInt32, n)
        L, rays = dr.zeros(mi.Color3f, n), dr.zeros(mi.UInt32, n)
        # A Python loop: ``rays`` is small and fixed, each iteration one shadow-ray batch.
        for _ in range(self.rays):
            ds, weight = emitter.sample_direction(si, sampler.next_2d(active), active)
            wo = si.to_local(ds.d)
            f = bsdf.eval(self.ctx, si, wo, active)
            c = dr.select(active & (ds.pdf > 0), f * weight, 0.0)
            trace = active & dr.any(c > 0)
            L += shadow.apply(c, shadow(si.spawn_ray(ds.d), trace))
            rays += dr.select(trace, 1, 0)
        return L / self.rays, rays
