"""Stochastic lightcuts integrator (``type="stochastic_lightcuts"``): an unbiased many-light
estimator on the Lightcuts light trees (Yuksel 2019, "Stochastic Lightcuts").

Per shading point a cut of at most ``cut_size`` nodes is chosen top-down by the clusters'
importance (their Lightcuts bound M·G·I; the geometric term alone for BSDFs without a material
bound, so any Mitsuba BSDF works), one light is sampled in every cut node by descending its
subtree with child probabilities ∝ importance, and its M·G·V·I is divided by its probability:
one shadow ray per cut node. The expected image is ``linear``'s over the same light set; the
noise falls as 1/spp. Algorithm and floors: :mod:`lightcuts.cut.stochastic`.

.. pluginparameters::

 * - cut_size
   - |int|
   - Cut nodes per shading point, hence shadow rays per sample, in [1, 1024] (default: 16).
     Below the number of light trees (light kinds in the scene) the cut is one node above
     them: one light per sample.
 * - clamp
   - |float|
   - Only 0 (the default): VPL clamping caps a VPL against the pixel's total and cannot be
     unbiased; the estimate matches ``linear`` with ``clamp=0``.
 * - area_samples, env_samples, seed, vpls, vpl_max_depth, indirect_only, atten_a, atten_b,
     atten_c, atten_dynamic_a/b/c, max_depth, hide_emitters, emission_spp, batch_size,
     progress, samples_per_pass, timeout
   -
   - As for ``linear`` (the same parameters give the same light set).
 * - stats
   - |bool|
   - Add the AOV channels ``cut_size`` (the largest cut among a sample's shading points) and
     ``shadow_rays``; ``integrator.stats`` then also holds the mean cut size (default: false).
"""
from __future__ import annotations

import mitsuba as mi

from lightcuts.tree.forest import LightForest
from lightcuts.integrators.base import ManyLightIntegrator
from lightcuts.cut.stochastic import ImportanceTable, StochasticCut

#: Largest cut: the per-lane heap lives in local memory (20 bytes an entry).
MAX_CUT_SIZE = 1024


class StochasticLightcutsIntegrator(ManyLightIntegrator):
    PLUGIN = "stochastic_lightcuts"
    STATS_AOVS = ("cut_size", "shadow_rays")
    STATS_MAX = ("cut_size",)

    def parse(self, p):
        super().parse(p)
        self.cut_size = p.int("cut_size", 16, 1, MAX_CUT_SIZE)
        if "clamp" in p.props and self.clamp > 0:
            raise ValueError(f"{self.PLUGIN}: parameter 'clamp' = {self.clamp!r} is invalid; "
                             "allowed: 0 (VPL clamping is biased; the estimator is unbiased "
                             "for the light set without it)")
        self.clamp = 0.0

    def prepare_lights(self, scene, lights):
        self.table = ImportanceTable(scene)
        self.forest = LightForest(lights, seed=self.seed)

    def radiance(self, scene, sampler, si, pixel):
        # shade() has no sampler argument; its light choices come from the render's sampler.
        self._sampler = sampler
        return super().radiance(scene, sampler, si, pixel)

    def shade(self, scene, si, bsdf, active, pixel):
        cut = StochasticCut(scene, self.forest, self.table, si, bsdf, active, self._sampler,
                            self.atten)
        L, size, rays = cut.estimate(self.cut_size)
        return L, [mi.Float(size), mi.Float(rays)]


def create(props):
    return StochasticLightcutsIntegrator(props)
