"""Linear integrator (``type="linear"``): the exact many-light baseline (system.md §4).

At the first non-delta hit of every camera ray it sums M·G·V·I over *every* point light of
the scene's light set, tracing one shadow ray for each light with M·G·I > 0. Exact for the
light set, and the reference every approximation in this package is measured against.

.. pluginparameters::

 * - area_samples
   - |int|
   - Point lights sampled over all area emitters together (default: 16384).
 * - env_samples
   - |int|
   - Directional lights an ``envmap`` / ``constant`` emitter is turned into (default: 16384).
 * - seed
   - |int|
   - Seed of the light-set sampling; the same seed gives the same set (default: 0).
 * - max_depth
   - |int|
   - Longest chain of delta (mirror, glass) bounces followed from the camera (default: 8).
 * - hide_emitters
   - |bool|
   - Hide directly visible emitters (default: false).
 * - stats
   - |bool|
   - Add the AOV channel ``shadow_rays`` and fill ``integrator.stats`` (default: false).
 * - batch_size
   - |int|
   - Samples (pixels × spp) per kernel launch; bounds memory (default: 2^20).
 * - progress
   - |bool|
   - Show a progress bar on renders that take more than a few seconds (default: true).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from lightcuts.lights import Kind
from lightcuts.render import ManyLightIntegrator
from lightcuts.shading import clamp_excess, sample_light, unshadowed


class LinearIntegrator(ManyLightIntegrator):
    PLUGIN = "linear"

    def shade(self, scene, si, bsdf, active, pixel):
        ctx = mi.BSDFContext()
        groups = self.light_set(scene).groups

        def each_light(group, L, rays, total=None):
            """Σ over the group of M·G·V·I; with ``total``, instead subtract the clamped excess
            of each light whose unshadowed contribution exceeds clamp × total."""
            n = len(group)

            def cond(i, L, rays):
                return active & (i < n)

            def body(i, L, rays):
                m = active & (i < n)
                s = sample_light(group, i, si, m, self.atten)
                c = unshadowed(bsdf, ctx, si, s, m)
                if total is not None:
                    c = clamp_excess(c, total, self.clamp)
                trace = m & dr.any(c > 0)
                visible = trace & ~scene.ray_test(s.ray, trace)
                L[visible] = L + (c if total is None else -c)
                rays[trace] = rays + 1
                return i + 1, L, rays

            i = dr.zeros(mi.UInt32, dr.width(active))
            _, L, rays = dr.while_loop((i, L, rays), cond, body,
                                       label=f"linear_{group.kind.label}")
            return L, rays

        L, rays = mi.Color3f(0.0), mi.Float(0.0)
        for group in groups.values():
            L, rays = each_light(group, L, rays)
        if self.clamp > 0 and Kind.VPL in groups:
            L, rays = each_light(groups[Kind.VPL], L, rays, total=mi.Color3f(L))
        return dr.maximum(L, 0.0), [rays]


def create(props):
    return LinearIntegrator(props)
