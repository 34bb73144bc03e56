"""The batched render loop shared by every many-light integrator.

For each batch of pixels (``batch_size`` samples per kernel launch, which bounds memory):
primary rays exactly as Mitsuba's own integrators sample them (a single-batch render uses the
same sample positions as ``mi.render`` with Mitsuba's integrators, which makes per-pixel
comparisons against ``direct`` meaningful), the emission seen by the camera (``hide_emitters``),
specular chains followed through delta BSDFs up to ``max_depth`` (thesis ch. 3–4.1: mirror and
refraction are handled by recursion before refinement), then the integrator's
:meth:`ManyLightIntegrator.shade` at the first non-delta hit. Per-pixel statistics become film
AOV channels, totals go to ``integrator.stats``.

Mitsuba's semantics (its SamplingIntegrator::render, src/render/integrator.cpp, and ``path``'s
sample, src/integrators/path.cpp): a film with ``sample_border`` is sampled over its crop grown
by the filter's ``border_size()`` on every side (:class:`SampleGrid`; nothing for the box
filter); ``samples_per_pass`` splits the samples into passes accumulated in one block (the
sample count must be a multiple); the alpha channel is ``path``'s ``valid_ray`` — 1 where the
environment shows, else where the camera ray reaches a surface (:meth:`coverage`). Mitsuba's
JIT render ignores ``timeout``; here it is checked after each pass. The light set is cached
per scene by :mod:`lightcuts.integrators.scene_cache` (not by ``id(scene)``: addresses are
reused).

Emission samples (``emission_spp`` > 0): the emission of the surfaces the camera sees directly
is a pixel-coverage integral that needs many camera samples (a tiny lamp covers a fraction of a
pixel), while a shading sample costs a whole cut. By linearity of the pixel integral the
image splits into that term and the rest; the first is estimated from ``emission_spp`` extra
camera rays per pixel (one intersection and an emitter evaluation each, their own sampler
stream), the rest from the ``spp`` shading samples, which then leave it out (they keep the
emission seen through delta chains). Each part is normalised by its own filter weights, so the
pixel is the sum of the two parts' usual estimates for any reconstruction filter; with the box
filter each is the plain mean and the expectation is exactly the one-estimator image's.
The emission rays are traced in the shading batch's own kernel, by one loop whose first
iteration intersects the lane's shading ray (:func:`first_hits`): Dr.Jit traces a call site of
``ray_intersect`` through every shape's code, which with 13,000 shapes costs ~1 s a launch —
as much as a separate emission pass took in all (README, "Time to error").
"""
from __future__ import annotations

import dataclasses
import math
import sys
import time

import drjit as dr
import mitsuba as mi
from tqdm import tqdm

from lightcuts import errors, memory
from lightcuts.arrays import uints
from lightcuts.lights.emitters import light_set_from_scene
from lightcuts.lights.light_set import Kind, LightSet
from lightcuts.params import Params, check_hide_emitters
from lightcuts.lights.evaluate import Attenuation
from lightcuts.lights.visibility import ShadowRays
from lightcuts.materials.bounds import SharpLobes
from lightcuts.lights.vpl import generate_vpls
from lightcuts.cut.tiles import TileOrder, tile_shape
from lightcuts.integrators.emitter_coverage import emitter_boxes, emitter_positions
from lightcuts.integrators.scene_cache import SceneCache
from lightcuts.scene import bsdfs, hit_shapes, null_bsdfs

#: largest emission_spp (a bound on the time: the rays are batched, memory does not grow)
MAX_EMISSION_SPP = 1 << 16
#: colour channels of a film block (RGB), and an emission block's: those and the filter weight
COLOURS = 3
EMISSION_CHANNELS = COLOURS + 1
#: first TEA counter of the emission samples' sampler seeds (the shading batches use 0, 1, ...)
EMISSION_STREAM = 1 << 31


class ManyLightIntegrator(mi.SamplingIntegrator):
    """Base class: parameter parsing, light-set construction and the render loop.

    Subclasses set ``PLUGIN``, extend :meth:`parse` and implement :meth:`shade`.
    """

    PLUGIN = "many-light"
    #: names of the per-pixel statistics :meth:`shade` returns, in order
    STATS_AOVS: tuple[str, ...] = ("shadow_rays",)
    #: those of them that a sample with several shading points (delta paths out of mixed
    #: BSDFs) reports as the largest, not the sum
    STATS_MAX: tuple[str, ...] = ()
    #: whether :meth:`shade` runs on its lanes in pixel tiles (:mod:`lightcuts.cut.tiles`):
    #: for integrators whose lanes' work varies in length and depends on nothing but the
    #: lane's own inputs (so any order gives the same image to the bit)
    TILE_LANES = False

    def __init__(self, props):
        check_variant(self.PLUGIN)
        check_hide_emitters(props, self.PLUGIN)
        base = props
        if "samples_per_pass" in props:
            # Mitsuba's constructor warns that it is deprecated in favour of its own choice of
            # passes, which this render loop does not use; it honours the parameter (render).
            base = mi.Properties(props)
            del base["samples_per_pass"]
        super().__init__(base)
        p = Params(props, self.PLUGIN)
        self.parse(p)
        p.check_unknown()
        self.stats: dict = {}
        self._lights = SceneCache()
        #: per lane of the batch being shaded, whether its camera sample lies in the film's
        #: crop (None: all do; False only for samples in the border of a film that
        #: has ``sample_border`` set, whose ``pixel`` is the nearest crop pixel)
        self.in_crop = None
        #: the batch's :class:`TileOrder` (or what builds it) while one renders with TILE_LANES
        self._tiles = None
        #: where the rough conductors and dielectrics of the scene being rendered are deltas
        self.sharp = SharpLobes(())

    def parse(self, p: Params) -> None:
        self.area_samples = p.int("area_samples", 16384)
        self.env_samples = p.int("env_samples", 16384)
        self.seed = p.int("seed", 0)
        self.hide_emitters = p.bool("hide_emitters", False)
        self.emission_spp = p.int("emission_spp", 0, 0, MAX_EMISSION_SPP)
        self.max_depth = p.int("max_depth", 8, 1, 64)
        self.collect_stats = p.bool("stats", False)
        # 2^18 measured: within 3% of 2^20 per sample, 40% less memory (batch_size.py).
        self.batch_size = p.int("batch_size", 1 << 18, 1, 1 << 28)
        self.progress = p.bool("progress", sys.stderr.isatty())
        # Indirect light as VPLs (instant radiosity).
        self.vpls = p.int("vpls", 0)
        self.vpl_max_depth = p.int("vpl_max_depth", 5)
        self.indirect_only = p.bool("indirect_only", False)
        if self.indirect_only and self.vpls == 0:
            raise ValueError(f"{self.PLUGIN}: indirect_only=true needs vpls > 0")
        self.clamp = p.float("clamp", 0.01)
        coeffs = [p.float(f"atten_{k}", 0.0, 0.0, 1e12) for k in "abc"]
        dynamic = [p.float(f"atten_dynamic_{k}", 0.0, 0.0, 1e12) for k in "abc"]
        dynamic_set = any(f"atten_dynamic_{k}" in p.props for k in "abc")
        self.atten = Attenuation(*coeffs, enabled=any(f"atten_{k}" in p.props for k in "abc"),
                                 dynamic=Attenuation(*dynamic, enabled=True) if dynamic_set
                                 else None)
        # Mitsuba's SamplingIntegrator reads these too (as the C++ render loop's settings:
        # ours honours them, see render()).
        self.samples_per_pass = p.int("samples_per_pass", 0, 1, 1 << 31) \
            if "samples_per_pass" in p.props else 0
        self.timeout = p.float("timeout", -1.0)

    def to_string(self) -> str:
        return f"{type(self).__name__}[plugin={self.PLUGIN}]"

    @property
    def emission_samples(self) -> int:
        """Emission samples traced per pixel: none where the camera sees no emission."""
        return 0 if self.hide_emitters or self.indirect_only else self.emission_spp

    # -- light set -------------------------------------------------------------------------
    def _key(self):
        """The parameters the light set depends on (the scene is the cache's own key)."""
        return (self.area_samples, self.env_samples, self.seed, self.vpls, self.vpl_max_depth,
                self.indirect_only, self.environment_in_light_set())

    def use_lights(self, scene, lights: LightSet) -> None:
        """Renders ``scene`` with exactly ``lights`` instead of the set built from its
        emitters (experiments, tests); the scene's emitters still show when visible."""
        if not len(lights):
            raise ValueError(f"{self.PLUGIN}: the light set is empty")
        memory.check_lights(len(lights), self.PLUGIN)
        self._lights.put(scene, self._key(), lights)
        self.prepare_lights(scene, lights)

    def light_set(self, scene):
        """The scene's point lights, built once per scene and parameter set (a scene at a
        freed scene's address gets its own: :mod:`lightcuts.integrators.scene_cache`)."""
        hit, lights = self._lights.lookup(scene, self._key())
        if hit:
            return lights
        memory.check_lights(self.area_samples + self.env_samples + 3 * self.vpls, self.PLUGIN)
        lights = light_set_from_scene(scene, self.area_samples, self.env_samples, self.seed,
                                      environment=self.environment_in_light_set())
        if self.vpls:
            vpls = generate_vpls(scene, self.vpls, self.vpl_max_depth, self.seed)
            groups = {} if self.indirect_only else dict(lights.groups)
            if len(vpls):
                groups[Kind.VPL] = vpls
            lights = LightSet(groups, lights.emitters, lights.scene_bbox)
        self._lights.put(scene, self._key(), lights)
        self.prepare_lights(scene, lights)
        return lights

    def check_scene(self, scene) -> None:
        """Refuses what the scene holds that this integrator would silently get wrong (a
        ValueError); run before each render and, by ``lightcuts.load_file``/``load_dict``, at
        load."""
        refuse_media(scene, self.PLUGIN)

    def shadow_rays(self, scene) -> ShadowRays:
        """Shadow-ray visibility in ``scene``: through at most ``max_depth`` pass-through
        (``null``, ``mask``) surfaces, as Mitsuba's ``path`` reaches that light."""
        return ShadowRays(scene, self.max_depth)

    def prepare_lights(self, scene, lights) -> None:
        """Hook for per-scene set-up after the light set is built (light trees, ...)."""

    def environment_in_light_set(self) -> bool:
        """Whether an ``envmap``/``constant`` emitter becomes ``env_samples`` directional lights
        (False: the integrator samples it itself, :mod:`lightcuts.lights.environment`)."""
        return True

    def invalidate(self) -> None:
        """Forget cached lights (call after the scene's emitters or geometry changed)."""
        self._lights.clear()

    # -- Mitsuba interface -------------------------------------------------------------------
    def aov_names(self):
        return list(self.STATS_AOVS) if self.collect_stats else []

    def sample(self, scene, sampler, ray, medium=None, active=True):
        raise RuntimeError(f"{self.PLUGIN}: render with mi.render(scene) (the integrator drives "
                           "its own batched render loop)")

    def shade(self, scene, si, bsdf, active, pixel):
        """Radiance reflected at ``si`` from the light set, and the per-lane statistics
        named in STATS_AOVS (as Floats). ``pixel`` is the lane's pixel index (row-major in
        the film's crop)."""
        raise NotImplementedError

    @errors.reported  # mi.render hides the message behind drjit.custom's (lightcuts.errors)
    def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
        if isinstance(sensor, int):
            sensor = scene.sensors()[sensor]
        self.check_scene(scene)
        self.sharp = SharpLobes(bsdfs(scene))
        t0 = time.perf_counter()
        lights = self.light_set(scene)
        build_seconds = time.perf_counter() - t0

        film = sensor.film()
        sampler = sensor.sampler().clone()
        if spp:
            sampler.set_sample_count(spp)
        spp = sampler.sample_count()
        spp_pass = self.pass_samples(spp)
        n_passes = spp // spp_pass
        # Lanes per camera sample: its gather points, each a sample of the sampler's own.
        g = self.lanes_per_sample()
        if g > 1:
            sampler.set_sample_count(spp * g)
        lanes = spp_pass * g
        sampler.set_samples_per_wavefront(lanes)
        film.prepare(self.aov_names())
        block = film.create_block()
        block.set_coalesce(block.coalesce() and spp_pass >= 4)

        grid = SampleGrid.of(film)
        n_pixels = grid.count
        self.batch_used = memory.fit_batch(self.batch_size, lanes)
        pixels_per_batch = max(1, min(self.batch_used // lanes, self.max_batch_pixels()))
        starts = range(0, n_pixels, pixels_per_batch)
        totals = {name: 0.0 for name in self.STATS_AOVS}
        maxima = {name: 0.0 for name in self.STATS_AOVS}
        t1 = time.perf_counter()
        emission = _EmissionSamples(scene, sensor, grid, self.emission_samples, lanes,
                                    n_passes, seed, block.has_border()) \
            if self.emission_samples else None
        bar = tqdm(total=n_pixels * n_passes, unit="px", delay=3.0, leave=False,
                   desc=self.PLUGIN, disable=not self.progress)
        passes = emission_spp = 0
        for p in range(n_passes):
            for b, start in enumerate(starts):
                count = min(pixels_per_batch, n_pixels - start)
                k = p * len(starts) + b  # the batch's sampler stream
                self.prepare_batch(scene, sensor, *grid.crop_span(start, count))
                # Batch 0 of pass 0 is seeded like Mitsuba's single-pass render.
                sampler.seed(seed if k == 0 else mi.sample_tea_32(seed, k)[0],
                             count * lanes)
                stats = self._render_batch(scene, sensor, sampler, block, grid, start, count,
                                           lanes, emission and emission.batch(p, k, count))
                dr.eval(block.tensor(), *stats, *(emission.state() if emission else ()))
                for name, s in zip(self.STATS_AOVS, stats):
                    totals[name] += float(dr.sum(mi.Float64(s))[0])
                    maxima[name] = max(maxima[name], float(dr.max(s)[0]))
                bar.update(count)
            passes += 1
            emission_spp += emission.pass_spp(p) if emission else 0
            # Mitsuba's timeout (Integrator::should_stop): here checked after each pass, so
            # every pixel has its first pass; the film normalises by the samples it got.
            if 0 < self.timeout < time.perf_counter() - t1:
                break
        bar.close()
        self.in_crop = self._tiles = None
        if emission:
            block = emission.added_to(block, sensor)
        film.put_block(block)
        image = film.develop() if develop else None
        if develop:
            dr.eval(image)
        render_seconds = time.perf_counter() - t1
        self.stats = self.summarize(lights, totals, maxima, n_pixels * lanes * passes,
                                    build_seconds=build_seconds, render_seconds=render_seconds)
        self.stats.update(emission_rays=(emission.n_positions if emission else 0) * emission_spp,
                          spp=spp_pass * passes,
                          passes=passes)
        return image

    def pass_samples(self, spp: int) -> int:
        """Samples per pixel of one pass: ``samples_per_pass`` (at most ``spp``, of which it
        must be a divisor, as Mitsuba's SamplingIntegrator::render requires), else all."""
        if not self.samples_per_pass:
            return spp
        per_pass = min(self.samples_per_pass, spp)
        if spp % per_pass:
            raise ValueError(f"{self.PLUGIN}: the sample count ({spp}) must be a multiple of "
                             f"parameter 'samples_per_pass' ({per_pass})")
        return per_pass

    def lanes_per_sample(self) -> int:
        """Lanes a camera sample takes: 1, or its gather points (multidimensional lightcuts),
        each traced as a sample of its own and shaded by :meth:`shade_into`."""
        return 1

    def max_batch_pixels(self) -> int:
        """Most pixels per batch for this integrator's own per-pixel memory (reconstruction
        cuts' tables); the batch size and the memory budget bound it too."""
        return 1 << 62

    def prepare_batch(self, scene, sensor, start: int, count: int) -> None:
        """Hook before the batch of pixels [start, start + count) (row-major in the film's
        crop) renders: reconstruction cuts compute their sparse samples here."""

    def summarize(self, lights, totals, maxima, n_samples, **times) -> dict:
        out = {"lights": lights.counts(), "total_lights": len(lights),
               "shadow_rays": int(totals["shadow_rays"]),
               "mean_shadow_rays": totals["shadow_rays"] / max(n_samples, 1), **times}
        if "cut_size" in totals:  # the cut-based integrators
            out["mean_cut_size"] = totals["cut_size"] / max(n_samples, 1)
            out["max_cut_size"] = int(maxima["cut_size"])
        return out

    def _render_batch(self, scene, sensor, sampler, block, grid, start, count, spp, emission):
        ray, weight, idx, splat = camera_rays(sensor, sampler, start, count, spp, grid)
        si = scene.ray_intersect(ray) if emission is None else \
            first_hits(scene, sensor, ray, idx, emission)
        pixel, self.in_crop = grid.crop_pixel(idx)
        # A packet's worth of one pixel's samples is a tile already.
        self._tiles = (grid.width, spp) if self.TILE_LANES and tile_shape(spp) != (1, 1) \
            else None
        L, stats = self.radiance(scene, sampler, si, pixel)
        channels = [c for c in (L * weight)]
        if mi.has_flag(sensor.film().flags(), mi.FilmFlags.Alpha):
            channels.append(dr.select(self.coverage(scene, si, idx), 1.0, 0.0))
        block.put(splat, channels + [mi.Float(1.0)] + (stats if self.collect_stats else []))
        return stats

    def coverage(self, scene, si, lane):
        """The alpha of camera samples whose first hit is ``si``, as Mitsuba's ``path``
        (src/integrators/path.cpp, ``valid_ray``) writes it: true where the environment is
        shown (``hide_emitters`` off), else where the ray reaches a surface. Crossings of
        ``null``-BSDF surfaces do not count: the ray goes on through them (a ``mask``'s
        pass-through chosen with its probability, by a hash of the lane, not the render's
        sampler)."""
        if scene.environment() is not None and not (self.hide_emitters or self.indirect_only):
            return dr.full(mi.Bool, True, dr.width(lane))
        if not null_bsdfs(scene):
            return mi.Bool(si.is_valid())
        ctx = mi.BSDFContext()
        seed = dr.opaque(mi.UInt32, self.seed)

        def crosses(si, active):
            return active & si.is_valid() & \
                mi.has_flag(si.bsdf().flags(), mi.BSDFFlags.Null)

        def cond(si, active, depth):
            return crosses(si, active) & (depth < self.max_depth)

        def body(si, active, depth):
            m = crosses(si, active) & (depth < self.max_depth)
            u = [mi.sample_tea_float32(lane, seed + 2 * depth + i, 4) for i in range(3)]
            bs, _ = si.bsdf().sample(ctx, si, u[0], mi.Point2f(u[1], u[2]), m)
            go = m & mi.has_flag(bs.sampled_type, mi.BSDFFlags.Null)
            si_next = scene.ray_intersect(si.spawn_ray(si.to_world(bs.wo)), go)
            si[go] = si_next
            active &= ~m | go
            return si, active, depth + 1

        dr.make_opaque(si)
        si, active, _ = dr.while_loop((si, mi.Bool(si.is_valid()),
                                       dr.zeros(mi.UInt32, dr.width(lane))), cond, body,
                                      label="coverage")
        return active & si.is_valid()

    def radiance(self, scene, sampler, si, pixel):
        """A camera ray's first hit ``si`` → radiance: emission, delta chains, and
        :meth:`shade` at every vertex with a smooth component (thesis ch. 3–4.1: specular by
        recursion).

        A vertex whose BSDF is purely delta (mirror, glass) is followed without shading. A
        vertex with both (``plastic``'s coat over its base, a mask's pass-through, a blend of
        glass and diffuse) is shaded for its smooth part — ``bsdf.eval`` holds no delta lobe —
        and the path goes on through the delta components, to be shaded again where it lands,
        up to ``max_depth`` delta bounces."""
        # With emission samples the emission seen directly is theirs (module doc).
        L = mi.Color3f(0.0) if self.hide_emitters or self.indirect_only or self.emission_spp \
            else si.emitter(scene).eval(si)
        throughput = mi.Color3f(1.0)
        active = mi.Bool(si.is_valid())
        depth = dr.zeros(mi.UInt32, dr.width(active))
        delta, mixed = delta_bsdfs(scene)
        if delta or self.sharp:
            si, L, throughput, active, depth = self._delta_chain(scene, sampler, si, L,
                                                                 throughput, active, depth)
        L, stats = self.shade_into(scene, si, active, pixel, L, throughput)
        if not mixed:
            return L, stats
        # One wave per delta bounce out of a mixed vertex (a Python loop bounded by max_depth,
        # each wave one set of kernels, ended early when no lane goes on).
        delta_ctx = mi.BSDFContext(mi.TransportMode.Radiance, mi.BSDFFlags.Delta)
        for _ in range(self.max_depth):
            go = active & _mixed(si) & (depth < self.max_depth)
            dr.eval(si, go, L, throughput, depth, stats)
            if not dr.any(go)[0]:
                break
            bs, w = si.bsdf().sample(delta_ctx, si, sampler.next_1d(go), sampler.next_2d(go),
                                     go)
            throughput = dr.select(go, throughput * w, 0.0)
            si = scene.ray_intersect(si.spawn_ray(si.to_world(bs.wo)), go & dr.any(w > 0))
            if not self.indirect_only:
                L += throughput * si.emitter(scene).eval(si, go)
            active = go & si.is_valid() & dr.any(throughput > 0)
            depth = dr.select(go, depth + 1, depth)
            si, L, throughput, active, depth = self._delta_chain(scene, sampler, si, L,
                                                                 throughput, active, depth)
            L, extra = self.shade_into(scene, si, active, pixel, L, throughput)
            stats = [dr.maximum(a, b) if name in self.STATS_MAX else a + b
                     for name, a, b in zip(self.STATS_AOVS, stats, extra)]
        return L, stats

    def shade_into(self, scene, si, active, pixel, L, throughput):
        """``L`` plus ``throughput`` × :meth:`shade` at ``si``, and the statistics: a hook for
        shading that shares work between lanes (gather points). With :attr:`TILE_LANES`,
        :meth:`shade` sees the lanes in pixel tiles and its results return to the batch's
        order (camera rays, sampler and film keep Mitsuba's)."""
        tiles = self.tile_order(pixel)
        if tiles is None:
            Ls, stats = self.shade(scene, si, si.bsdf(), active, pixel)
        else:
            # One kernel for everything the gathers read (each would evaluate its own source
            # apart, tracing the camera rays once per field), and for what else the batch
            # keeps of that kernel.
            dr.eval(si, active, pixel, L, throughput, self.in_crop)
            in_crop, self.in_crop = self.in_crop, tiles.tiled(self.in_crop)
            try:
                si_t = tiles.tiled(si)
                Ls, stats = self.shade(scene, si_t, si_t.bsdf(), tiles.tiled(active),
                                       tiles.tiled(pixel))
            finally:
                self.in_crop = in_crop
            dr.eval(Ls, stats)  # one refinement kernel for all of them (as above)
            Ls, stats = tiles.back(Ls), [tiles.back(s) for s in stats]
        L += throughput * Ls
        return L, stats

    def tile_order(self, pixel) -> TileOrder | None:
        """The batch's lanes (in pixels ``pixel``) in tiles of one packet's samples, built
        once per batch; None without :attr:`TILE_LANES` or outside the render loop."""
        tiles = self._tiles
        if tiles is None:
            return None
        if not isinstance(tiles, TileOrder):
            width, spp = tiles
            tiles = self._tiles = TileOrder(pixel, width, spp)
        return tiles

    def follow_delta(self, scene, sampler, si, active):
        """Follows the camera rays whose first hits are ``si`` through purely delta surfaces
        (mirror, glass) up to ``max_depth``, as the render does before shading: the surfaces
        they reach and which lanes are still active there (reconstruction's grid samples)."""
        n = dr.width(active)
        zero = dr.zeros(mi.Color3f, n)
        si, _, _, active, _ = self._delta_chain(scene, sampler, si, zero, zero + 1.0, active,
                                                dr.zeros(mi.UInt32, n))
        return si, active

    def _delta_chain(self, scene, sampler, si, L, throughput, active, depth):
        """Follows purely delta surfaces (mirror, glass, and rough conductors and dielectrics
        where their roughness is below SHARP_ALPHA) until a surface with a smooth component,
        adding the emission seen through them."""
        ctx = mi.BSDFContext()
        sharp = self.sharp

        def is_delta(si, active):
            flags = si.bsdf().flags()
            delta = active & mi.has_flag(flags, mi.BSDFFlags.Delta) & \
                ~mi.has_flag(flags, mi.BSDFFlags.Smooth)
            return delta | sharp.at(si, active) if sharp else delta

        def cond(sampler, si, L, throughput, active, depth):
            return is_delta(si, active) & (depth < self.max_depth)

        def body(sampler, si, L, throughput, active, depth):
            m = is_delta(si, active) & (depth < self.max_depth)
            bs, w = si.bsdf().sample(ctx, si, sampler.next_1d(m), sampler.next_2d(m), m)
            throughput[m] = throughput * w
            si_next = scene.ray_intersect(si.spawn_ray(si.to_world(bs.wo)), m)
            if not self.indirect_only:
                L[m] = L + throughput * si_next.emitter(scene).eval(si_next, m)
            active[m] = si_next.is_valid() & dr.any(throughput > 0)
            si[m] = si_next
            depth[m] = depth + 1
            return sampler, si, L, throughput, active, depth

        # Literal fields of ``si`` (e.g. zero differentials) would otherwise be presumed
        # constant by the loop recorder and fail when a bounce writes them.
        dr.make_opaque(si, L, throughput)
        sampler, si, L, throughput, active, depth = dr.while_loop(
            (sampler, si, L, throughput, active, depth), cond, body, label="delta_chain")
        return si, L, throughput, active & ~is_delta(si, active), depth


def check_variant(plugin: str) -> None:
    """The integrators compute in RGB (Color3f light sets, luminance bounds): refuse any other
    Mitsuba variant at construction, with its name (spectral and monochrome variants fail deep
    in the render otherwise)."""
    variant = mi.variant() or ""
    if not variant.endswith("_rgb") or variant.startswith("scalar"):
        raise ValueError(f"{plugin}: variant {variant} is not supported; use an *_rgb JIT "
                         "variant (llvm_ad_rgb, cuda_ad_rgb)")


@dataclasses.dataclass(frozen=True)
class SampleGrid:
    """The integer positions a render's camera samples start from, as Mitsuba's
    SamplingIntegrator::render lays them out (src/render/integrator.cpp): the film's crop,
    ``width`` × ``height`` pixels, grown by ``border`` pixels on each side when the film
    has ``sample_border`` set (the reconstruction filter's ``border_size()``: 0 for the box filter,
    2 for the default Gaussian), so that samples just outside the crop splat their filter
    tails onto its edge pixels. Lanes are row-major over the grown grid."""
    width: int
    height: int
    border: int = 0

    @classmethod
    def of(cls, film) -> "SampleGrid":
        size = film.crop_size()
        border = int(film.rfilter().border_size()) if film.sample_border() else 0
        return cls(int(size[0]), int(size[1]), border)

    @property
    def columns(self) -> int:
        return self.width + 2 * self.border

    @property
    def rows(self) -> int:
        return self.height + 2 * self.border

    @property
    def count(self) -> int:
        return self.columns * self.rows

    def position(self, index):
        """Each lane's sample position in pixels from the crop's corner (Vector2u, or Vector2i
        with a border: negative outside)."""
        if not self.border:
            return mi.Vector2u(index % self.width, index // self.width)
        return mi.Vector2i(mi.Int32(index % self.columns) - self.border,
                           mi.Int32(index // self.columns) - self.border)

    def crop_pixel(self, index):
        """(the nearest crop pixel, row-major, whether the position is in the crop) of each
        lane; the mask is None without a border (every position is a pixel of the crop)."""
        if not self.border:
            return index, None
        pos = self.position(index)
        inside = (pos.x >= 0) & (pos.x < self.width) & (pos.y >= 0) & (pos.y < self.height)
        x = mi.UInt32(dr.clip(pos.x, 0, self.width - 1))
        y = mi.UInt32(dr.clip(pos.y, 0, self.height - 1))
        return y * self.width + x, inside

    def crop_span(self, start: int, count: int) -> tuple[int, int]:
        """(start, count) in the crop's row-major pixels of the whole rows whose nearest
        pixels lanes [start, start + count) have (themselves without a border)."""
        if not self.border:
            return start, count
        first = min(max(start // self.columns - self.border, 0), self.height - 1)
        last = min(max((start + count - 1) // self.columns - self.border, 0), self.height - 1)
        return first * self.width, (last - first + 1) * self.width


def camera_rays(sensor, sampler, start: int, count: int, spp: int, grid=None):
    """The primary rays of sample positions [start, start + count) (row-major in ``grid``,
    by default the film's :class:`SampleGrid`: its crop, and its border if it samples one),
    ``spp`` each, sampled as Mitsuba's own integrators sample them; with each ray its weight,
    its position index and where the film splats it (the pixel for the box filter, the
    sample's position otherwise)."""
    idx = dr.arange(mi.UInt32, count * spp)
    idx = idx // dr.opaque(mi.UInt32, spp) + dr.opaque(mi.UInt32, start)
    ray, weight, splat = camera_ray(sensor, sampler, idx, grid=grid)
    return ray, weight, idx, splat


def camera_ray(sensor, sampler, index, active=True, grid=None):
    """(ray, weight, splat position) of one camera sample at each lane's position ``index`` of
    ``grid`` (by default the film's :class:`SampleGrid`)."""
    film = sensor.film()
    size = film.crop_size()
    grid = grid or SampleGrid.of(film)
    pos = grid.position(index)
    pos_f = mi.Vector2f(pos) + mi.Vector2f(film.crop_offset()) + sampler.next_2d(active)
    scale = dr.rcp(mi.ScalarVector2f(size))
    offset = -mi.ScalarVector2f(film.crop_offset()) * scale
    aperture = sampler.next_2d(active) if sensor.needs_aperture_sample() else mi.Point2f(0.5)
    t = sensor.shutter_open()
    if sensor.shutter_open_time() > 0:
        t += sampler.next_1d(active) * sensor.shutter_open_time()
    wavelength = sampler.next_1d(active) if mi.is_spectral else 0.0
    ray, weight = sensor.sample_ray_differential(t, wavelength, dr.fma(pos_f, scale, offset),
                                                 aperture, active)
    splat = mi.Vector2f(pos) + mi.Vector2f(film.crop_offset()) \
        if film.rfilter().is_box_filter() else pos_f
    return mi.Ray3f(ray), weight, splat


class _EmissionSamples:
    """The emission samples' block (RGB + weight, the film's size, filter and border) and
    their sampler, seeded per shading batch from its own stream. With several passes, pass p
    traces its share of ``emission_spp`` (:meth:`pass_spp`). Only the positions that may see
    an emitter trace them (:mod:`lightcuts.integrators.emitter_coverage`); with a filter wider
    than a pixel those are grown by twice its radius, so that every pixel an emission sample
    reaches has its whole footprint sampled (each pixel is normalised by its own weights)."""

    def __init__(self, scene, sensor, grid: SampleGrid, emission_spp: int, spp: int,
                 n_passes: int, seed: int, border: bool):
        film = sensor.film()
        rfilter = film.rfilter()
        dilate = 0 if rfilter.is_box_filter() else 2 * math.ceil(rfilter.radius())
        positions = emitter_positions(emitter_boxes(scene), sensor, grid, dilate)
        self.n_positions = grid.count if positions is None else len(positions)
        self.covered = None  # every position, or a mask over the grid
        if positions is not None:
            self.covered = dr.zeros(mi.Bool, grid.count)
            if len(positions):
                dr.scatter(self.covered, True, uints(positions))
        self.seed = seed
        self.grid = grid
        self.emission_spp, self.n_passes = emission_spp, n_passes
        # A shading batch's lanes share its pixels' emission samples (first_hits).
        self.per_lane, self.extra = divmod(self.pass_spp(0), spp)
        self.shading_spp = spp
        self.block = mi.ImageBlock(film.crop_size(), film.crop_offset(), EMISSION_CHANNELS,
                                   film.rfilter(), border=border, coalesce=emission_spp >= 4)
        self.sampler = sensor.sampler().clone()
        self.sampler.set_sample_count(spp)
        self.sampler.set_samples_per_wavefront(spp)

    def pass_spp(self, p: int) -> int:
        """Emission samples per pixel of pass ``p``."""
        share, rest = divmod(self.emission_spp, self.n_passes)
        return share + (p < rest)

    def batch(self, p: int, k: int, count: int) -> "_EmissionSamples":
        """Set up for the batch of stream ``k`` (shading batches: 0, 1, ...) of pass ``p``."""
        self.per_lane, self.extra = divmod(self.pass_spp(p), self.shading_spp)
        # Its own stream: the shading batches are seeded with seed and TEA(seed, k < 2^31).
        self.sampler.seed(mi.sample_tea_32(self.seed, EMISSION_STREAM + k)[0],
                          count * self.shading_spp)
        return self

    def state(self):
        return self.block.tensor(), self.sampler

    def added_to(self, block, sensor):
        """``block`` (the shading samples') with the emission samples' estimate added to its
        colour channels, scaled by each pixel's shading weight: the film divides every
        channel by that weight, which leaves shading mean + emission mean (module doc)."""
        weight_channel = COLOURS + int(mi.has_flag(sensor.film().flags(), mi.FilmFlags.Alpha))
        tensor = _plus_emission(block.tensor(), self.block.tensor(), weight_channel)
        return mi.ImageBlock(tensor, block.offset(), block.rfilter(), border=block.has_border())


def first_hits(scene, sensor, ray, pixel, emission: _EmissionSamples):
    """The first hits of the shading rays ``ray`` (one lane each, in ``pixel``), and, in the
    same loop, the lanes' share of their pixels' emission samples, splatted into
    ``emission.block``: one call site of ``ray_intersect`` and of the emitters' ``eval`` for
    the whole batch (module doc). Iteration 0 intersects the shading ray, iterations
    1..k the lane's k emission rays (the pixel's ``emission_spp`` spread over its shading
    lanes)."""
    n = dr.width(pixel)
    lane = dr.arange(mi.UInt32, n) % dr.opaque(mi.UInt32, emission.shading_spp)
    share = dr.opaque(mi.UInt32, emission.per_lane) + \
        dr.select(lane < dr.opaque(mi.UInt32, emission.extra), 1, 0)
    if emission.covered is not None:
        share = dr.select(dr.gather(mi.Bool, emission.covered, pixel), share, 0)
    hit = dr.zeros(mi.SurfaceInteraction3f, n)
    dr.make_opaque(hit)

    def cond(sampler, hit, j):
        return j <= share

    def body(sampler, hit, j):
        go = j <= share
        shading = go & (j == 0)
        sample = go & ~shading
        ray_e, weight, splat = camera_ray(sensor, sampler, pixel, sample, emission.grid)
        si = scene.ray_intersect(mi.Ray3f(dr.select(shading, ray, ray_e)), go)
        value = si.emitter(scene, sample).eval(si, sample) * weight
        emission.block.put(splat, [c for c in value] + [mi.Float(1.0)], sample)
        hit[shading] = si
        return sampler, hit, j + 1

    # Dr.Jit's loop optimisation traces a loop twice to drop its unchanged state: here that
    # would trace every shape's and emitter's code twice.
    with dr.scoped_set_flag(dr.JitFlag.OptimizeLoops, False):
        _, hit, _ = dr.while_loop((emission.sampler, hit, dr.zeros(mi.UInt32, n)), cond,
                                  body, label="first_hits")
    return hit


def _plus_emission(tensor, emission, weight_channel: int):
    """``tensor`` (an (H, W, C) block: colour, [alpha], weight, AOVs) plus, in its colour
    channels, ``emission``'s (H, W, RGB + weight) normalised value times the pixel's weight
    in ``tensor``; a pixel no emission sample reached gets nothing."""
    h, w, c = (int(n) for n in tensor.shape)
    i = dr.arange(mi.UInt32, h * w * c)
    pixel, channel = i // c, i % c
    colour = channel < COLOURS
    value = dr.gather(mi.Float, emission.array, pixel * EMISSION_CHANNELS + channel, colour)
    e_weight = dr.gather(mi.Float, emission.array, pixel * EMISSION_CHANNELS + COLOURS)
    s_weight = dr.gather(mi.Float, tensor.array, pixel * c + weight_channel)
    add = dr.select(colour & (e_weight > 0), value * s_weight / e_weight, 0.0)
    return mi.TensorXf(tensor.array + add, tensor.shape)


def _mixed(si):
    """Lanes whose BSDF has delta components besides smooth ones."""
    flags = si.bsdf().flags()
    return mi.has_flag(flags, mi.BSDFFlags.Delta) & mi.has_flag(flags, mi.BSDFFlags.Smooth)


def delta_bsdfs(scene) -> tuple[bool, bool]:
    """Whether some BSDF of the scene has a delta component, and whether one has both delta
    and smooth ones. A scene without delta BSDFs skips the delta chain: its loop traces a
    call to every BSDF's ``flags()`` (0.4 s of a render with 1,300 shapes)."""
    flags = [b.flags() for b in bsdfs(scene)]
    has = lambda f, flag: mi.has_flag(f, flag)
    delta = [f for f in flags if has(f, mi.BSDFFlags.Delta)]
    return bool(delta), any(has(f, mi.BSDFFlags.Smooth) for f in delta)


def refuse_media(scene, plugin: str) -> None:
    """Raises a one-line ValueError naming the first participating medium of ``scene`` and the
    shape side, sensor or emitter it is attached to: point lights carry no light through media
    (no VPLs in volumes) and shadow rays do not attenuate, so a scene with one would render as
    if it were vacuum."""
    sites = []
    for shape in hit_shapes(scene):
        for side in ("interior", "exterior"):
            sites.append((getattr(shape, f"{side}_medium")(),
                          f"the {side} of shape {_name(shape)}"))
    sites += [(sensor.get_medium(), f"sensor {_name(sensor)}") for sensor in scene.sensors()]
    sites += [(e.get_medium(), f"emitter {_name(e)}") for e in scene.emitters()]
    for medium, where in sites:
        if medium is not None:
            kind = medium.class_name().removesuffix("Medium").lower() or "medium"
            raise ValueError(f"{plugin}: participating medium {_name(medium)} ({kind}) on "
                             f"{where} is not supported: lightcuts' integrators have no "
                             "volumetric transport (use Mitsuba's volpath)")


def _name(obj) -> str:
    """An object's id in quotes, or its class where the scene gave it none."""
    ident = obj.id()
    return f"'{ident}'" if ident and not ident.startswith("_unnamed_") else obj.class_name()
