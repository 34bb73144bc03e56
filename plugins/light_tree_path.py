"""Many-light path tracer (``type="light_tree_path"``): Mitsuba's ``path`` with next-event
estimation through a light tree (pbrt-v4's BVHLightSampler; Cycles' light tree).

The loop is Mitsuba's unidirectional path tracer (``path``; written after its Python sibling
``prb``): emission seen along the path weighted by MIS against emitter sampling, next-event
estimation at every vertex with a smooth BSDF component, BSDF sampling of the next direction,
Russian roulette from ``rr_depth`` on, any Mitsuba BSDF. One change: the emitter of each
next-event estimate is chosen by :class:`lightcuts.tree.emitter_tree.LightTreeSampler` at the
shading point — ∝ each light cluster's bounded importance (power · cos / d²) instead of
Mitsuba's uniform (or ``sampling_weight``) choice — and sampled continuously by Mitsuba's
``emitter.sample_direction``; when a BSDF sample hits an emitter, the MIS weight uses the
probability the tree would have chosen that emitter from the previous vertex. The sampler's
dimensions go as in ``path`` (per vertex: one 2D sample for the emitter choice — the tree
rescales its x — and the point on the emitter, the BSDF's 1D and 2D, Russian roulette's 1D), so
stratified and low-discrepancy samplers pay as they do there (tests/test_stratified.py). From
the second frame of the same scene, spp and film on, a frame's kernels are recorded once with
``dr.freeze`` and replayed (any seed): tracing the loop, every emitter's code in it, is the
larger part of a small frame's time. The expected image is the same as ``path``'s
(tests/test_light_tree_path.py).

.. pluginparameters::

 * - max_depth
   - |int|
   - Longest path, in segments, as in ``path``: 1 shows only emitters seen directly, -1 is
     unbounded (default: -1).
 * - rr_depth
   - |int|
   - Depth from which Russian roulette may end a path (default: 5).
 * - hide_emitters
   - |bool|
   - Hide directly visible emitters (default: false).
 * - mix
   - |float|
   - Share of the uniform choice mixed into every node's child probability, in [0, 1]: keeps
     every emitter's probability above zero where the importance bound is approximate; 1 is
     Mitsuba's uniform emitter choice (default: 0.01).
 * - split
   - |float|
   - Adaptive tree splitting, in [0, 0.5]: the first node of the descent whose children both
     have probability ≥ ``split`` gets one next-event sample below each child (at most two
     per vertex; :meth:`LightTreeSampler.sample_split`); 0 = off, one sample (default: 0).
 * - emission_spp
   - |int|
   - Extra camera rays per pixel that evaluate only the emission they hit, in [0, 65536],
     as lightcuts' ``emission_spp`` (:mod:`lightcuts.integrators.base`): the emission seen
     directly comes from them and the ``spp`` paths leave it out. A sub-pixel lamp's
     coverage noise then falls with these cheap rays (one intersection each) instead of
     with whole paths. RGB variants; ignored with ``hide_emitters`` and by renders that do
     not develop the film (default: 0, off).
"""
from __future__ import annotations

import gc

import drjit as dr
import mitsuba as mi
import numpy as np

from lightcuts import errors
from lightcuts.arrays import uints
from lightcuts.integrators.base import (EMISSION_STREAM, MAX_EMISSION_SPP, SampleGrid,
                                        camera_ray, refuse_media)
from lightcuts.integrators.emitter_coverage import emitter_boxes, emitter_positions
from lightcuts.integrators.scene_cache import SceneCache
from lightcuts.tree.emitter_tree import LightTreeSampler, facing_normal
from lightcuts.params import Params, check_hide_emitters

_UNBOUNDED = 0xFFFFFFFF
#: lanes a pixel position of the emission samples, each looping over its share of them
_EMISSION_LANES = 64


class LightTreePathIntegrator(mi.SamplingIntegrator):
    PLUGIN = "light_tree_path"

    def __init__(self, props):
        check_hide_emitters(props, self.PLUGIN)
        super().__init__(props)
        p = Params(props, self.PLUGIN)
        depth = p.int("max_depth", -1, -1, 2**31 - 1)
        self.max_depth = _UNBOUNDED if depth < 0 else depth
        self.rr_depth = p.int("rr_depth", 5, 1, 2**31 - 1)
        self.mix = p.float("mix", 0.01, 0.0, 1.0)
        self.split = p.float("split", 0.0, 0.0, 0.5)
        p.bool("hide_emitters", False)
        self.emission_spp = p.int("emission_spp", 0, 0, MAX_EMISSION_SPP)
        if self.emission_spp and (mi.is_spectral or mi.is_polarized):
            raise ValueError(f"{self.PLUGIN}: parameter 'emission_spp' needs an RGB variant "
                             f"(this is {mi.variant()})")
        p.known.update({"samples_per_pass", "timeout"})  # read by mi.SamplingIntegrator
        p.check_unknown()
        self._trees = SceneCache()
        self._emitter_boxes = SceneCache()  # the emission rays' (_emission_positions)
        # A few recordings (LRU): a user alternating sensors, spp or scenes keeps them warm.
        self._in_frame = False
        self._configurations = set()
        self._frozen = dr.freeze(self._render_frame, limit=4, warn_after=1 << 30)

    def light_tree(self, scene) -> LightTreeSampler:
        """The scene's light tree, built once per scene (a scene at a freed scene's address
        gets its own: :mod:`lightcuts.integrators.scene_cache`; call :meth:`invalidate` after
        editing its emitters in place)."""
        return self._trees.get(scene, (self.mix, self.split),
                               lambda: LightTreeSampler(scene, self.mix, self.split))

    def invalidate(self) -> None:
        self._trees.clear()
        self._emitter_boxes.clear()

    def check_scene(self, scene) -> None:
        """Refuses (one line naming it) a participating medium: this path tracer has no
        volumetric path (Mitsuba's ``volpath`` has), so it would render the medium as vacuum.
        ``lightcuts.load_*`` calls it at load, :meth:`render` at every frame."""
        refuse_media(scene, self.PLUGIN)

    @errors.reported
    def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
        if not self._in_frame:
            self.check_scene(scene)
        tree = self.light_tree(scene)  # host-side build, outside Mitsuba's traced render
        # Dr.Jit's loop optimisation re-traces a loop to drop its unchanged state; tracing
        # twice cost more (~0.3 s a frame) than the few unchanged variables do in the kernel.
        with dr.scoped_set_flag(dr.JitFlag.OptimizeLoops, False):
            # Without emitters there is nothing to trace, and Dr.Jit cannot record the
            # (empty) emitter calls: the scene offers no instance to traverse. Mitsuba's
            # render calls this method again (a virtual call through the Python override):
            # inside the frozen frame it goes straight to Mitsuba's.
            if not (develop and tree.n_emitters) or self._in_frame:
                return super().render(scene, sensor, seed, spp, develop, evaluate)
            # A frame's kernels are recorded and then replayed (dr.freeze): tracing the
            # path loop, with every emitter's code in it, is most of a small frame's time
            # (1,000 lamps at 64²: ~0.7 s of CPU a frame). The tree's state is an input, the
            # seed opaque, so a replay reads this scene's tree and this seed; a new spp,
            # film size or tree layout records anew. A recording costs ~1.3 traces, so the
            # first frame of a configuration is traced plainly: a single render (a fresh
            # integrator per frame, as `lightcuts compare` times them) pays nothing extra.
            seed = mi.UInt32(seed)  # an int, or mi.render's UInt32
            dr.make_opaque(seed)
            camera = scene.sensors()[sensor] if isinstance(sensor, int) else sensor
            film = camera.film()
            # An input, as the tree: a replay reads this camera's positions.
            positions = self._emission_positions(scene, camera)
            key = (id(tree), spp, id(film), tuple(film.size()))
            first = key not in self._configurations
            if first:
                if len(self._configurations) > 16:
                    self._configurations.clear()
                self._configurations.add(key)
            freeze = dr.flag(dr.JitFlag.KernelFreezing) and not first
            with dr.scoped_set_flag(dr.JitFlag.KernelFreezing, freeze), no_collection():
                return self._frozen(scene, sensor, seed, spp, tree.device_state(), positions)

    def _render_frame(self, scene, sensor, seed, spp, tree_state, positions):
        self._in_frame = True
        sensor = scene.sensors()[sensor] if isinstance(sensor, int) else sensor
        try:
            if not self._emission_apart():
                img = super().render(scene, sensor, seed, spp, True, True)
            else:
                super().render(scene, sensor, seed, spp, False, True)
                self._put_emission(scene, sensor, seed, spp or sensor.sampler().sample_count(),
                                   positions)
                img = sensor.film().develop()
        finally:
            self._in_frame = False
        # The sampler's state after the frame is a lazy function of the whole path loop; a
        # frozen function evaluates the state it leaves, which would run the loop a second
        # time. Every frame seeds the sampler anew, so the state left is a fresh one.
        sensor.sampler().seed(0, 1)
        return img

    def _emission_apart(self) -> bool:
        """Whether the frame being traced takes its directly seen emission from the emission
        samples (only frames that develop, all of which run in :meth:`_render_frame`)."""
        return self._in_frame and self.emission_spp > 0 and not self.hide_emitters

    def _emission_positions(self, scene, sensor):
        """The film positions that may see an emitter (:mod:`lightcuts.integrators.
        emitter_coverage`) first, the rest of the array (one entry a position, so a recorded
        frame fits every camera) an invalid position; None without emission samples."""
        if not (self.emission_spp and not self.hide_emitters):
            return None
        grid = SampleGrid.of(sensor.film())
        boxes = self._emitter_boxes.get(scene, None, lambda: emitter_boxes(scene))
        positions = emitter_positions(boxes, sensor, grid)
        if positions is None:
            positions = np.arange(grid.count, dtype=np.uint32)
        padded = np.full(grid.count, grid.count, np.uint32)
        padded[:len(positions)] = positions
        return uints(padded)

    def _put_emission(self, scene, sensor, seed, spp: int, positions) -> None:
        """Splats ``emission_spp`` camera rays at each valid one of ``positions``, each the
        emission it hits, into the film the paths filled. Their weight channel gets nothing
        and each value is scaled by spp / emission_spp, so the film's normalisation by the
        paths' weights leaves the paths' mean plus the emission rays' mean (exact for the box
        filter, whose weights are the sample counts); the positions left out see no
        emission. Lanes: ``_EMISSION_LANES`` a position, each looping over its share, which
        bounds memory; the invalid positions' lanes, at the end, do nothing."""
        film = sensor.film()
        grid = SampleGrid.of(film)
        lanes = min(self.emission_spp, _EMISSION_LANES)
        n = grid.count * lanes
        sampler = sensor.sampler().clone()
        sampler.set_sample_count(lanes)
        sampler.set_samples_per_wavefront(lanes)
        sampler.seed(mi.sample_tea_32(mi.UInt32(seed), EMISSION_STREAM)[0], n)
        lane = dr.arange(mi.UInt32, n)
        index = lane // lanes
        per, extra = divmod(self.emission_spp, lanes)
        share = per + dr.select(lane % lanes < extra, 1, 0)
        index = dr.gather(mi.UInt32, positions, index)
        share = dr.select(index < grid.count, share, 0)
        block = film.create_block()
        zeros = [mi.Float(0.0)] * (block.channel_count() - 3)
        scale = spp / self.emission_spp

        def body(sampler, j):
            go = j < share
            ray, weight, splat = camera_ray(sensor, sampler, index, go, grid)
            si = scene.ray_intersect(ray, go)
            value = si.emitter(scene, go).eval(si, go) * weight * scale
            block.put(splat, [c for c in value] + zeros, go)
            return sampler, j + 1

        dr.while_loop((sampler, dr.zeros(mi.UInt32, n)), lambda s, j: j < share, body,
                      label="emission_spp")
        film.put_block(block)

    def to_string(self) -> str:
        return (f"LightTreePathIntegrator[max_depth={self.max_depth}, "
                f"rr_depth={self.rr_depth}, mix={self.mix}, split={self.split}, "
                f"emission_spp={self.emission_spp}]")

    @dr.syntax
    def sample(self, scene, sampler, ray, medium=None, active=True):
        tree = self.light_tree(scene)
        ctx = mi.BSDFContext()
        ray = mi.Ray3f(ray)
        # Loop state that stays width 1 while the loop is wider makes Dr.Jit trace the loop
        # body a second time (with 1,000 emitters a trace costs ~0.3 s a frame, mostly their
        # traced sample_direction/eval/pdf_direction): the time, which no bounce changes, and
        # the previous vertex (the MIS walk's loop reads it) start at the loop's width.
        width = dr.width(ray.o)
        ray.time = ray.time + dr.zeros(mi.Float, width)
        L = mi.Spectrum(0.0)
        beta = mi.Spectrum(1.0)
        eta = mi.Float(1.0)
        depth = mi.UInt32(0)
        active = mi.Bool(active) & (self.max_depth > 0)
        valid_ray = mi.Bool(self._environment_shown(scene))
        si_prev = dr.zeros(mi.SurfaceInteraction3f, width)
        bsdf_pdf_prev = mi.Float(1.0)
        bsdf_delta_prev = mi.Bool(True)
        one_sided_prev = dr.zeros(mi.Bool, width)

        si = scene.ray_intersect(ray, mi.RayFlags.All, True, active)
        if dr.hint(self.hide_emitters, mode="scalar"):
            si = self._skip_emitters(scene, ray, si, active)

        while active:
            bsdf = si.bsdf(ray)
            # Emission reached by the previous BSDF sample, MIS-weighted against the tree.
            shown = mi.Bool(active)
            if dr.hint(self.hide_emitters, mode="scalar"):
                shown &= ~((depth == 0) & ~si.is_valid())
            elif dr.hint(self._emission_apart(), mode="scalar"):
                shown &= depth > 0  # the emission samples' (_put_emission)
            ds = mi.DirectionSample3f(scene, si=si, ref=si_prev)
            em_pdf = tree.pdf_emitter_direction(si_prev, ds, shown & ~bsdf_delta_prev,
                                                one_sided_prev)
            L += beta * _mis(bsdf_pdf_prev, em_pdf) * ds.emitter.eval(si, shown)

            active_next = active & (depth + 1 < self.max_depth) & si.is_valid()
            # Next-event estimation with the emitter chosen through the tree.
            active_em = active_next & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
            # A BSDF without transmission only gathers light from si.wi's side: the tree's
            # importance then leaves out emitters wholly behind the surface.
            one_sided = ~mi.has_flag(bsdf.flags(), mi.BSDFFlags.Transmission)
            if dr.hint(self.split > 0 and tree.n_finite > 1, mode="scalar"):
                # Adaptive splitting: one or two emitters (LightTreeSampler.sample_split),
                # each shaded in one traced loop body (the emitters' code traced once).
                # Each choice re-uses its 2D sample's x for the point on the emitter.
                s_a, s_b = sampler.next_2d(), sampler.next_2d()
                idx_a, p_a, u_a, idx_b, p_b, u_b = tree.sample_split(
                    si.p, facing_normal(si), s_a.x, s_b.x, active_em, one_sided)
                s_a.x, s_b.x = u_a, u_b
                k = dr.zeros(mi.UInt32, width)
                more = mi.Bool(active_em)
                while more:
                    first = k == 0
                    act = more & (dr.select(first, p_a, p_b) > 0)
                    ds, em_weight = tree.sample_emitter_direction_of(
                        scene, si, dr.select(first, idx_a, idx_b), dr.select(first, p_a, p_b),
                        dr.select(first, s_a, s_b), act)
                    act &= ds.pdf != 0
                    bsdf_val, bsdf_pdf = bsdf.eval_pdf(ctx, si, si.to_local(ds.d), act)
                    mis_em = dr.select(ds.delta, 1.0, _mis(ds.pdf, bsdf_pdf))
                    L[act] += beta * mis_em * bsdf_val * em_weight
                    k += 1
                    more &= (k < 2) & (p_b > 0)
            else:
                # One 2D sample for the choice and the point on the emitter, then the BSDF's
                # 1D and 2D, then Russian roulette's 1D: path's dimensions, in path's order,
                # so that stratified and low-discrepancy samplers pay as they do there.
                ds, em_weight = tree.sample_emitter_direction(scene, si, sampler.next_2d(),
                                                              active_em, one_sided)
                active_em &= ds.pdf != 0
                bsdf_val, bsdf_pdf = bsdf.eval_pdf(ctx, si, si.to_local(ds.d), active_em)
                mis_em = dr.select(ds.delta, 1.0, _mis(ds.pdf, bsdf_pdf))
                L[active_em] += beta * mis_em * bsdf_val * em_weight

            bs, bsdf_weight = bsdf.sample(ctx, si, sampler.next_1d(), sampler.next_2d(),
                                          active_next)
            ray = si.spawn_ray(si.to_world(bs.wo))
            eta *= bs.eta
            beta *= bsdf_weight
            valid_ray |= active & si.is_valid() & \
                ~mi.has_flag(bs.sampled_type, mi.BSDFFlags.Null)
            si_prev = dr.detach(si, True)
            bsdf_pdf_prev = bs.pdf
            bsdf_delta_prev = mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta)
            one_sided_prev = mi.Bool(one_sided)
            depth[si.is_valid()] += 1

            # Russian roulette as in ``path``: keep path weights near one, cancelling η².
            beta_max = dr.max(mi.unpolarized_spectrum(beta))
            active_next &= beta_max != 0
            rr_prob = dr.minimum(beta_max * eta * eta, 0.95)
            rr_active = depth >= self.rr_depth
            beta[rr_active] *= dr.rcp(rr_prob)
            active_next &= ~rr_active | (sampler.next_1d() < rr_prob)

            si = scene.ray_intersect(ray, mi.RayFlags.All, False, active_next)
            active = active_next
        return dr.select(valid_ray, L, 0.0), valid_ray, []

    def _environment_shown(self, scene) -> bool:
        return not self.hide_emitters and scene.environment() is not None

    def _skip_emitters(self, scene, ray, si, active):
        """With hide_emitters, the camera ray passes through area emitters (as ``path``)."""
        skip = active & si.is_valid() & (si.shape.emitter() != None)  # noqa: E711
        ray_skip = si.spawn_ray(ray.d)
        pi = self.skip_area_emitters(scene, ray_skip, True, skip)
        si_skip = pi.compute_surface_interaction(ray_skip, mi.RayFlags.All, skip)
        return dr.select(skip, si_skip, si)


def _mis(pdf_a, pdf_b):
    """Power heuristic, 0 where undefined (Mitsuba's mis_weight)."""
    a2, b2 = pdf_a * pdf_a, pdf_b * pdf_b
    w = a2 / (a2 + b2)
    return dr.select(dr.isfinite(w), w, 0.0)


class no_collection:
    """No garbage collection while a frame is recorded: a collection there frees other
    objects' device memory, which Dr.Jit cannot record (``enqueue_host_func``), and the
    process aborts (seen in the test suite, which leaves cyclic garbage of earlier scenes;
    reproduced by ``gc.collect()`` inside any ``dr.freeze`` call). Collection resumes after.
    Wrap every call of a frozen function in it (the tests' and benchmarks' frozen `path`
    too)."""

    def __enter__(self):
        self.enabled = gc.isenabled()
        gc.disable()

    def __exit__(self, *exc):
        if self.enabled:
            gc.enable()


def create(props):
    return LightTreePathIntegrator(props)
