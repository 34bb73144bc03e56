"""Stochastic lightcuts integrator (``type="stochastic_lightcuts"``): an unbiased many-light
estimator on the Lightcuts light trees (Yuksel 2019, "Stochastic Lightcuts").

Per shading point a cut of at most ``cut_size`` nodes is chosen top-down by the clusters'
importance (their Lightcuts bound M·G·I; the geometric term alone for BSDFs without a material
bound, so any Mitsuba BSDF works), one light is sampled in every cut node by descending its
subtree with child probabilities ∝ importance, and its M·G·V·I is divided by its probability:
one shadow ray per cut node. An environment map is sampled by Mitsuba instead (its own
importance sampling, ``env_rays`` shadow rays), so the estimate is unbiased for the scene, with
no discretisation floor; with ``env_sampling="light_set"`` the map is ``env_samples``
directional lights in the trees and the expected image is ``linear``'s over the same light
set. The noise falls as 1/spp. Algorithm and floors: :mod:`lightcuts.cut.stochastic`.

.. pluginparameters::

 * - cut_size
   - |int|
   - Cut nodes per shading point, hence shadow rays per sample, in [1, 1024] (default: 16).
     Below the number of light trees (light kinds in the scene) the cut is one node above
     them: one light per sample.
 * - env_sampling
   - |string|
   - ``emitter`` (default): an ``envmap``/``constant`` emitter is sampled by Mitsuba, unbiased
     for the scene; ``light_set``: as ``env_samples`` directional lights in the trees,
     unbiased for the light set (``linear``'s expectation).
 * - env_rays
   - |int|
   - Environment samples (shadow rays) per shading point with ``env_sampling=emitter``, in
     [1, 64] (default: 1).
 * - clamp
   - |float|
   - Only 0 (the default): VPL clamping caps a VPL against the pixel's total and cannot be
     unbiased; the estimate matches ``linear`` with ``clamp=0``.
 * - area_samples, env_samples, seed, vpls, vpl_max_depth, indirect_only, atten_a, atten_b,
     atten_c, atten_dynamic_a/b/c, max_depth, hide_emitters, emission_spp, batch_size,
     progress, samples_per_pass, timeout
   -
   - As for ``linear`` (the same parameters give the same light set; ``env_samples`` only
     counts with ``env_sampling=light_set``).
 * - stats
   - |bool|
   - Add the AOV channels ``cut_size`` (the largest cut among a sample's shading points) and
     ``shadow_rays``; ``integrator.stats`` then also holds the mean cut size (default: false).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from lightcuts.cut.stochastic import ImportanceTable, StochasticCut
from lightcuts.integrators.base import ManyLightIntegrator
from lightcuts.lights.environment import EnvironmentSampler
from lightcuts.tree.forest import LightForest

#: Largest cut: the per-lane heap lives in local memory (8 bytes an entry).
MAX_CUT_SIZE = 1024
#: how an environment map is estimated: sampled by Mitsuba (unbiased for the scene) or as
#: ``env_samples`` directional lights in the trees (unbiased for the light set, like ``linear``)
ENV_SAMPLING = ("emitter", "light_set")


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
        self.env_sampling = p.choice("env_sampling", "emitter", ENV_SAMPLING)
        self.env_rays = p.int("env_rays", 1, 1, 64)

    def environment_in_light_set(self) -> bool:
        return self.env_sampling == "light_set"

    def prepare_lights(self, scene, lights):
        # An environment-lit scene without other lights leaves the trees empty.
        self.forest = LightForest(lights, seed=self.seed) if len(lights) else None
        self.table = ImportanceTable(scene, self.forest)
        self.environment = None if self.environment_in_light_set() else \
            EnvironmentSampler(self.env_rays)

    def radiance(self, scene, sampler, si, pixel):
        # shade() has no sampler argument; its light choices come from the render's sampler.
        self._sampler = sampler
        return super().radiance(scene, sampler, si, pixel)

    def shade(self, scene, si, bsdf, active, pixel):
        n = dr.width(active)
        L, size, rays = dr.zeros(mi.Color3f, n), dr.zeros(mi.UInt32, n), dr.zeros(mi.UInt32, n)
        shadow = self.shadow_rays(scene)
        if self.forest is not None:
            cut = StochasticCut(shadow, self.forest, self.table, si, bsdf, active,
                                self._sampler, self.atten)
            L, size, rays = cut.estimate(self.cut_size)
        if self.environment is not None:
            env, env_rays = self.environment.estimate(scene, shadow, si, bsdf,
                                                        self._sampler, active)
            L, rays = L + env, rays + env_rays
        return L, [mi.Float(size), mi.Float(rays)]


def create(props):
    return StochasticLightcutsIntegrator(props)
