"""Linear integrator (``type="linear"``): the exact many-light baseline (thesis A.5).

At the first non-delta hit of every camera ray it sums M·G·V·I over *every* point light of
the scene's light set, tracing one shadow ray for each light with M·G·I > 0 (it passes
through ``mask`` / ``null`` surfaces, weighted by their transmission). Exact for the light
set, and the reference every approximation in this package is measured against.

The render loop (``lightcuts/integrators/base.py``, shared by ``ward``, ``lightcuts`` and
``stochastic_lightcuts``) follows Mitsuba's SamplingIntegrator: the same camera samples, a
film's ``sample_border`` (samples over the filter's border around the crop), ``path``'s
alpha (1 where a surface is hit or a visible environment shows). RGB JIT variants only.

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
   - Most delta bounces followed from the camera: through mirrors and glass (and rough
     conductors and dielectrics where their roughness is below 1e-3), and out of BSDFs with a
     delta part besides a smooth one (``plastic``'s coat, a ``mask``'s holes), whose smooth
     part is shaded at every vertex; also the most ``mask`` / ``null`` surfaces a shadow ray
     passes through (default: 8).
 * - hide_emitters
   - |bool|
   - Hide directly visible emitters (default: false).
 * - emission_spp
   - |int|
   - Extra camera rays per pixel, in [0, 65536], for the emission of the surfaces (and the
     environment) the camera sees directly: one intersection and an emitter evaluation
     each, no shading; the ``spp`` shading samples then leave that term out and keep the
     rest (emission seen through delta chains included). Same expected image; visible
     lamps' pixel coverage, which needs many camera samples, stops costing a shading sample
     each. Each part is normalised by its own filter weights, so any reconstruction filter
     works (box: exactly the same expectation). Nothing is traced with ``hide_emitters`` or
     ``indirect_only``. 0 = the shading samples carry it (default: 0).
 * - stats
   - |bool|
   - Add the AOV channel ``shadow_rays`` and fill ``integrator.stats`` (default: false).
 * - batch_size
   - |int|
   - Samples (pixels × spp) per kernel launch; bounds memory, ~230 bytes a sample (default:
     2^18, chosen by benchmarks/batch_size.py).
 * - progress
   - |bool|
   - Show a progress bar on renders that take more than a few seconds (default: true when
     standard error is a terminal).
 * - vpls
   - |int|
   - Light paths traced from the emitters for indirect light as VPLs (instant radiosity);
     0 = direct light only (default: 0).
 * - vpl_max_depth
   - |int|
   - Surface hits per light path, each depositing a VPL (default: 5).
 * - indirect_only
   - |bool|
   - Render only the VPLs' contribution, no direct light or emission (default: false).
 * - clamp
   - |float|
   - Cap on one VPL's contribution as a fraction of the pixel's total, in [0, 1]; 0 disables
     (default: 0.01). Trades the 1/d² spikes of nearby VPLs (noise) for a darkening bias
     where a few VPLs dominate (corners).
 * - atten_a, atten_b, atten_c
   - |float|
   - VPL distance attenuation G = cos φ / (1 + a + b·d + c·d²) (thesis §4.2.1) when any is
     given; otherwise the physical cos φ / d² (default: unset).
 * - atten_dynamic_a, atten_dynamic_b, atten_dynamic_c
   - |float|
   - The same for VPLs on moving geometry (kind ``vpl_dynamic``, crowd framework: own tree,
     own law) when any is given; otherwise they follow ``atten_*`` (default: unset).
 * - samples_per_pass
   - |int|
   - Render in passes of this many samples per pixel, accumulated in the film; the sample
     count must be a multiple of it, as in Mitsuba (default: unset, one pass).
 * - timeout
   - |float|
   - Seconds after which no further pass starts, checked after each pass (the first always
     completes; the film normalises each pixel by the samples it got). Mitsuba's own JIT
     render ignores it. ≤ 0: none (default: -1).
"""
from __future__ import annotations

from lightcuts.integrators.linear import linear
from lightcuts.integrators.base import ManyLightIntegrator


class LinearIntegrator(ManyLightIntegrator):
    PLUGIN = "linear"

    def shade(self, scene, si, bsdf, active, pixel):
        L, rays = linear(self.shadow_rays(scene), si, bsdf, self.light_set(scene), active,
                         self.atten, self.clamp)
        return L, [rays]


def create(props):
    return LinearIntegrator(props)
