"""Ward integrator (``type="ward"``): adaptive shadow testing (Ward 1994; thesis A.4).

Tests lights for visibility in decreasing order of their potential contribution M·G·I until
the untested potential is below ``threshold`` × the current estimate, then adds the untested
part scaled by ``visibility_estimate``. Same light set as ``linear`` and ``lightcuts``; with
threshold 0 it equals ``linear``.

.. pluginparameters::

 * - threshold
   - |float|
   - Relative bound on the untested potential, ≥ 0 (default: 0.02).
 * - visibility_estimate
   - |float|
   - Visibility assumed for the untested lights, in [0, 1] (default: 0.5).
 * - sorted_lights
   - |int|
   - Largest potentials each shading point sorts and tests in order (default: 512); smaller
     lights, when the criterion needs them, are tested in index order.
 * - area_samples, env_samples, seed, vpls, vpl_max_depth, indirect_only, clamp, atten_a,
     atten_b, atten_c, atten_dynamic_a/b/c, max_depth, hide_emitters, emission_spp, stats,
     batch_size, progress, samples_per_pass, timeout
   -
   - As for ``linear``.
"""
from __future__ import annotations

from lightcuts.integrators.base import ManyLightIntegrator
from lightcuts.integrators.ward import ward


class WardIntegrator(ManyLightIntegrator):
    PLUGIN = "ward"

    def parse(self, p):
        super().parse(p)
        self.threshold = p.float("threshold", 0.02)
        self.visibility_estimate = p.float("visibility_estimate", 0.5, 0.0, 1.0)
        self.sorted_lights = p.int("sorted_lights", 512, 1, 8192)

    def shade(self, scene, si, bsdf, active, pixel):
        L, rays = ward(self.shadow_rays(scene), si, bsdf, self.light_set(scene), active,
                       self.threshold, self.visibility_estimate, self.sorted_lights, self.atten,
                       self.clamp)
        return L, [rays]


def create(props):
    return WardIntegrator(props)
