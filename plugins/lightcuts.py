"""Lightcuts integrator (``type="lightcuts"``): bounded-error many-light rendering
(Walter et al. 2005; thesis ch. 3–4.1).

Builds one light tree per light kind from the same light set as ``linear`` (same parameters,
same seed, same lights), then refines a cut per shading point until every cluster's error bound
is below ``threshold`` × the current estimate (and, with VPLs, the root-sum-square of the VPL
clusters' bounds below 3 × that), all pixels of a batch in lock-step with their shadow rays
traced together.

.. pluginparameters::

 * - threshold
   - |float|
   - Relative error bound per cluster, ≥ 0 (default: 0.02 — Weber's law: 2% is
     invisible in most scenes). 0 refines to the exact linear sum (up to ``max_cut``).
 * - criterion
   - |string|
   - Stopping rule: ``rms`` (every cluster's bound below ``threshold`` × the estimate, and the
     root-sum-square of the bounds below 3 × ``threshold`` × the estimate where errors add up:
     VPLs, sphere emitters, and samples whose own BSDF is glossy; environment directions on
     other samples take the per-cluster bound at ``threshold`` / 2 instead; otherwise the same
     as ``max``: the rule that keeps pixels within 2 × ``threshold`` of ``linear``) or ``max``
     (Walter et al.'s per-cluster rule alone: with VPLs 2–3× fewer shadow rays,
     99th-percentile error 2–5.5 × ``threshold``) (default: rms).
 * - max_cut
   - |int|
   - Largest cut per shading point (default: 1000); reached only where the relative
     criterion cannot be met (dark or shadowed regions).
 * - threshold_map
   - |string|
   - Path of a single-channel EXR of per-pixel thresholds at film resolution; overrides
     ``threshold`` (default: none). From Python, ``integrator.set_threshold_map(array)``
     sets an in-memory map (the crowd framework's feeler-ray map).
 * - representative
   - |string|
   - ``random`` (probability I_child / I_parent, unbiased) or ``brightest`` (the brighter
     child, the crowd framework's choice: no flicker) (default: random).
 * - clamp
   - |float|
   - Cap on a single *leaf* VPL's contribution as a fraction of the pixel's total, in
     [0, 1], applied after the cut is final (clusters are handled by refinement); 0 disables
     (default: 0.01).
 * - reconstruction
   - |bool|
   - Reconstruction cuts (Walter et al. 2005 §5): full cuts at a sparse grid of pixels, and
     every pixel refines its own cut but takes a representative's visibility from the grid
     samples around it where they agree, tracing the ray itself where they do not. 1.9–3.7×
     fewer shadow rays at 256² on the shipped scenes, the same error criterion except where an
     occluder thinner than the spacing falls between samples (see
     ``lightcuts/cut/reconstruction.py``); not faster on the LLVM backend, whose lock-step loop
     traces a ray for a whole SIMD packet while any lane needs it (README); refused in scenes
     with null/mask BSDFs, whose shadow rays pass partly (default: false).
 * - reconstruction_spacing
   - |int|
   - Grid spacing in pixels, in [1, 64] (default: 4: the fewest rays on the shipped scenes).
     Each camera sample of a pixel borrows from the same four grid samples, so with many
     samples per pixel 1 or 2 pays too.
 * - reconstruction_tolerance
   - |float|
   - Relative agreement, ≥ 0, between the estimates I·M·G of a node at the pixel and at each
     grid sample required to borrow a *visible* verdict, for nodes brighter than
     ``threshold`` × the sample's total (dimmer ones cannot break the criterion) (default:
     0.25).
 * - gather_points
   - |int|
   - Multidimensional lightcuts (Walter et al. 2006): each camera sample becomes this many
     gather points over the pixel (and the lens), in [1, 64], each a sample of the sampler,
     that share one cut in the product of their gather tree and the light trees
     (``lightcuts/cut/multidim.py``); 1: one cut per sample (default: 1). A cut then holds
     up to ``max_cut`` × ⌈√G⌉ pairs (at most 16384), or ``max_cut`` while it has found no
     light; ``rms`` counts every pair (a gather cluster's errors are often most of their
     bounds, and the pairs of one light cluster with single points err alike), and where a light cluster's error can be most of its bound
     (wide cones, glossy lobes, sky directions, VPLs) a pair's key is its bound ×
     (group weight / gather cluster's weight)^0.35, so that splitting the gather side alone
     does not end the cut; ``max`` is the per-pair rule alone (fewer rays, the criterion
     against ``linear`` not held: docs). With VPLs, ``clamp`` caps each gather point's leaf
     VPLs against that point's own total, as ``linear`` does. Needs a box reconstruction
     filter; not with ``reconstruction``. ``stats`` adds the AOV ``gather_points``.
 * - area_samples, env_samples, seed, vpls, vpl_max_depth, indirect_only, atten_a, atten_b,
     atten_c, atten_dynamic_a/b/c, max_depth, hide_emitters, emission_spp, batch_size, progress,
     samples_per_pass, timeout
   -
   - As for ``linear``.
 * - stats
   - |bool|
   - Add the AOV channels ``cut_size`` (the largest cut among a sample's shading points)
     and ``shadow_rays`` (all of them); ``integrator.stats`` then also holds the mean and max
     cut size. With ``reconstruction``, the AOV counts a pixel's own rays and the totals in
     ``integrator.stats`` include the grid samples' (also apart, ``sparse_shadow_rays``)
     (default: false).
"""
from __future__ import annotations

import os

import drjit as dr
import mitsuba as mi
import numpy as np

from lightcuts import errors
from lightcuts.arrays import floats
from lightcuts.cut.refine import CRITERIA, Refiner, refine
from lightcuts.cut.multidim import MAX_GATHER, GatherTree, ProductGraph, refine_pairs
from lightcuts.cut.tiles import tile_order, tile_shape
from lightcuts.tree.forest import LightForest
from lightcuts.materials.bounds import MaterialTable
from lightcuts.cut.reconstruction import Reconstruction
from lightcuts.integrators.base import ManyLightIntegrator
from lightcuts.scene import null_bsdfs


class LightcutsIntegrator(ManyLightIntegrator):
    PLUGIN = "lightcuts"
    STATS_AOVS = ("cut_size", "shadow_rays")
    STATS_MAX = ("cut_size",)
    TILE_LANES = True  # a lane's cut is its own: refined in pixel tiles (lightcuts/cut/tiles.py)

    def parse(self, p):
        super().parse(p)
        self.threshold = p.float("threshold", 0.02)
        # The per-lane heap lives in local memory (28 bytes an entry with its slot arrays):
        # 16384 entries fit the LLVM backend's thread stacks (measured; a larger heap
        # overflows them).
        self.max_cut = p.int("max_cut", 1000)
        self.representative = p.choice("representative", "random", ("random", "brightest"))
        self.criterion = p.choice("criterion", "rms", CRITERIA)
        self.reconstruction = p.bool("reconstruction", False)
        self.reconstruction_spacing = p.int("reconstruction_spacing", 4, 1, 64)
        self.reconstruction_tolerance = p.float("reconstruction_tolerance", 0.25, 0.0)
        #: the reconstruction-cuts strategy (None: plain lightcuts everywhere)
        self.reconstructor = Reconstruction(
            self.reconstruction_spacing, self.reconstruction_tolerance, self.refine_at,
            self.follow_delta) if self.reconstruction else None
        self.gather_points = p.int("gather_points", 1, 1, MAX_GATHER)
        if self.gather_points > 1:
            if self.reconstruction:
                raise ValueError("lightcuts: gather_points > 1 is not supported with "
                                 "reconstruction=true (multidimensional cuts borrow no "
                                 "visibility); use gather_points=1")
            self.STATS_AOVS = LightcutsIntegrator.STATS_AOVS + ("gather_points",)
        self._gather_waves = 0
        self.threshold_map_path = p.string("threshold_map", "")
        self._threshold_map = None
        if self.threshold_map_path:
            self.set_threshold_map(load_threshold_map(self.threshold_map_path),
                                   f"threshold_map {self.threshold_map_path}")

    def set_threshold_map(self, data, name: str = "threshold_map (in memory)") -> None:
        """Per-pixel thresholds for the next renders: an (H, W) array at film resolution
        (row-major, like the film), or None for the uniform ``threshold``."""
        if data is None:
            self._threshold_map = None
            return
        data = np.asarray(data, np.float32)
        if data.ndim == 3 and data.shape[2] == 1:
            data = data[..., 0]
        if data.ndim != 2:
            raise ValueError(f"lightcuts: {name} must be an (H, W) array; got shape "
                             f"{data.shape}")
        if not np.all(np.isfinite(data)) or data.min() < 0:
            raise ValueError(f"lightcuts: {name} must hold finite values >= 0")
        self._threshold_map_name = name
        self._threshold_map = (data.shape, floats(data))

    def check_scene(self, scene):
        super().check_scene(scene)
        if self.reconstruction and null_bsdfs(scene):
            raise ValueError("lightcuts: reconstruction=true is not supported in a scene with "
                             "null/mask BSDFs (its shadow rays pass partly: no yes/no "
                             "visibility to borrow); render it with reconstruction=false")

    def prepare_lights(self, scene, lights):
        self.materials = MaterialTable(scene)
        self.forest = LightForest(lights, self.representative, self.seed)

    def thresholds(self, pixel):
        if self._threshold_map is None:
            return mi.Float(self.threshold)
        return dr.gather(mi.Float, self._threshold_map[1], pixel)

    @errors.reported
    def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
        if isinstance(sensor, int):
            sensor = scene.sensors()[sensor]
        if self._threshold_map is not None:
            (h, w), size = self._threshold_map[0], sensor.film().crop_size()
            if (w, h) != (int(size[0]), int(size[1])):
                raise ValueError(f"lightcuts: {self._threshold_map_name} is "
                                 f"{w}x{h} but the film is {size[0]}x{size[1]}")
        if self.reconstructor:
            self.reconstructor.reset()
        rfilter = sensor.film().rfilter()
        if self.gather_points > 1 and not rfilter.is_box_filter():
            raise ValueError(f"lightcuts: gather_points > 1 needs a box reconstruction filter "
                             f"(the film's is {rfilter.class_name()}): a group's gather points "
                             "share one estimate, splatted into their pixel")
        self._gather_waves = 0
        self._crop_width = int(sensor.film().crop_size()[0])
        try:
            return super().render(scene, sensor, seed, spp, develop, evaluate)
        finally:
            if self.reconstructor:
                self.reconstructor.samples = None

    def lanes_per_sample(self):
        return self.gather_points

    def max_batch_pixels(self):
        if not self.reconstructor:
            return super().max_batch_pixels()
        return self.reconstructor.max_batch_pixels()

    def prepare_batch(self, scene, sensor, start, count):
        if self.reconstructor:
            self.reconstructor.prepare(scene, sensor, start, count)

    def summarize(self, lights, totals, maxima, n_samples, **times):
        sparse = self.reconstructor.sparse_rays if self.reconstructor else 0
        if self.reconstructor:  # the grid samples' rays are the pixels' too
            totals = dict(totals, shadow_rays=totals["shadow_rays"] + sparse)
        out = super().summarize(lights, totals, maxima, n_samples, **times)
        if self.reconstructor:
            out["sparse_shadow_rays"] = sparse
        return out

    def refine_at(self, scene, si, bsdf, active, pixel, make_refiner):
        """Lightcuts at the shading points ``si`` (film pixels ``pixel``), with the Refiner
        ``make_refiner(threshold, scene, forest, si, bsdf, material, atten, shadow)`` (plain,
        recording grid samples, or reconstructing): the CutResult and the emission there,
        which counts in the stopping criterion."""
        mat = self.materials.at(si, bsdf, active)
        threshold = self.thresholds(pixel)
        refiner = make_refiner(threshold, scene, self.forest, si, bsdf, mat, self.atten,
                               self.shadow_rays(scene))
        base = dr.select(active, si.emitter(scene).eval(si, active), 0.0)
        return refine(refiner, active, threshold, self.max_cut, base, self.clamp,
                      self.criterion), base

    def shade_into(self, scene, si, active, pixel, L, throughput):
        """With gather points: every group of ``gather_points`` lanes refines one cut in the
        product graph (:mod:`lightcuts.cut.multidim`), each point weighted by its path
        throughput over G (so points reached through delta chains or out of mixed BSDFs
        count as they would alone); every lane of the group gets the group's estimate and
        statistics (the film averages the G lanes back to the group's value; Mitsuba's
        cameras give every ray the weight 1)."""
        G = self.gather_points
        if G == 1:
            return super().shade_into(scene, si, active, pixel, L, throughput)
        bsdf = si.bsdf()
        n = dr.width(active)
        mat = self.materials.at(si, bsdf, active)
        weight = dr.select(active, throughput / G, 0.0)
        self._gather_waves += 1
        tree = GatherTree(si, mat, weight, active, G)
        first = dr.arange(mi.UInt32, tree.n_groups) * G
        group_pixel = dr.gather(mi.UInt32, pixel, first)
        graph = ProductGraph(scene, self.forest, tree, self.atten, self.shadow_rays(scene),
                             tile_order(group_pixel, self._crop_width, tile_shape()))
        threshold = self.thresholds(group_pixel)
        base = dr.block_sum(weight * dr.select(active, si.emitter(scene).eval(si, active), 0.0),
                            G)
        points = dr.block_sum(dr.select(active & dr.any(weight > 0), 1.0, 0.0), G)
        res = refine_pairs(graph, points > 0, threshold, self.max_cut, base, self.criterion,
                           seed=self.seed * 7919 + self._gather_waves, clamp=self.clamp)
        group = dr.arange(mi.UInt32, n) // G
        stats = [dr.gather(mi.Float, v, group) for v in
                 (mi.Float(res.cut_size), mi.Float(res.shadow_rays), points)]
        return L + dr.gather(mi.Color3f, res.L, group), stats

    def shade(self, scene, si, bsdf, active, pixel):
        make = None
        if self.reconstructor:
            # Samples in the film's border (sample_border) trace their own rays: their grid
            # cell would be extrapolated beyond its samples.
            make = self.reconstructor.make_refiner(
                pixel, active if self.in_crop is None else active & self.in_crop)
        if make is None:
            def make(threshold, *args):
                return Refiner(*args)
        res, _ = self.refine_at(scene, si, bsdf, active, pixel, make)
        return res.L, [mi.Float(res.cut_size), mi.Float(res.shadow_rays)]


def load_threshold_map(path: str) -> np.ndarray:
    if not os.path.isfile(path):
        raise FileNotFoundError(f"lightcuts: threshold_map not found: {path}")
    data = np.array(mi.Bitmap(path), dtype=np.float32)
    if data.ndim == 3 and data.shape[2] != 1:
        raise ValueError(f"lightcuts: threshold_map {path} has {data.shape[2]} channels; "
                         "expected a single-channel EXR")
    return data.reshape(data.shape[0], data.shape[1])


def create(props):
    return LightcutsIntegrator(props)
