"""The per-frame crowd pipeline (thesis ch. 2): every stage a function of its own, driven by
:class:`FrameRenderer`.

1. ``geometry``: the agents are posed for the frame (crowd.motion → crowd.scene);
2. ``direct``: Lightcuts over the point lights of the scene's emitters, uniform ``threshold``,
   ``direct_spp`` samples per pixel (the light set and its tree built once, and again only
   for a frame whose moving lights, crowd/lights.py, stand elsewhere than at the last build:
   in the ``geometry`` stage);
3. ``vpls``: VPLs for indirect light — on static geometry and on the agents, with the stable
   candidate scheme (crowd.stable_vpl) or per-frame random particle tracing;
4. ``map``: the feeler-ray threshold map (crowd.threshold);
5. ``indirect``: Lightcuts over two light trees, static VPLs and agents' VPLs, each with its own
   attenuation, refined per pixel to the map's threshold; brightest representatives in the
   stable scheme;
6. ``mlaa``: morphological antialiasing of the final image (lightcuts.image.mlaa) where the
   direct pass took one sample per pixel.

A frame is a pure function of the config and the frame number. Pixels are sampled on a fixed
grid (crowd.scene: the pixel's centre at one sample, n × n points at n²), the same in every
frame, so that a static pixel changes only when its lighting does; the direct pass takes more
of them than the indirect one because agents' silhouettes and contact shadows are sharp in
direct light. The stable VPLs' random numbers come from the config's seed alone, the
per-frame random VPLs' from the seed and the frame.
"""
from __future__ import annotations

import dataclasses
import time

import mitsuba as mi
import numpy as np

import lightcuts
from lightcuts.lights.emitters import light_set_from_scene
from lightcuts.lights.light_set import Kind, LightSet
from lightcuts.image.mlaa import mlaa
from lightcuts.scene import load_dict

from .config import CrowdConfig
from .motion import bob, facing, simulate, walk_cycle
from .scene import CrowdScene
from .stable_vpl import CrowdCandidates, frame_vpls
from .threshold import ThresholdMap, threshold_map

LAYERS = ("direct", "indirect", "threshold", "cut_size", "shadow_rays")


@dataclasses.dataclass
class FrameResult:
    frame: int
    #: final RGB (direct + indirect, after MLAA when enabled), (H, W, 3) float32
    rgb: np.ndarray
    #: named layers: "direct", "indirect" (H, W, 3); "threshold", "cut_size", "shadow_rays"
    #: (H, W) float32 (cut size and shadow rays per pixel of both passes together)
    layers: dict[str, np.ndarray]
    #: seconds per stage ("geometry", "direct", "vpls", "map", "indirect", "mlaa") and counts
    #: ("vpls_static", "vpls_dynamic", "mean_cut_size", "shadow_rays_per_pixel")
    stats: dict[str, float]


def frame_seed(seed: int, frame: int) -> int:
    """A seed distinct per frame (the per-frame random VPLs)."""
    return int(mi.sample_tea_32(seed, frame + 1)[0])


def pixel_seed(seed: int) -> int:
    """The pixel sampler's seed: the same in every frame (see module doc)."""
    return int(mi.sample_tea_32(seed, 0)[0])


def _integrator(config: CrowdConfig, **extra):
    props = {"type": "lightcuts", "max_cut": config.max_cut, "stats": True, "progress": False,
             "area_samples": config.area_samples, "env_samples": config.env_samples,
             "seed": config.seed, "clamp": config.clamp}
    props.update(extra)
    return load_dict(props)


def indirect_integrator(config: CrowdConfig, type: str = "lightcuts", **extra):
    """An integrator for the indirect pass: hidden emitters, no emission through specular
    chains (that is the direct layer's), the config's clamping and the two VPL trees'
    attenuations. ``type="linear"`` gives the exact sum over the same VPLs (benchmarks)."""
    props = {"clamp": config.clamp, "hide_emitters": True, "stats": True, "progress": False}
    # an attenuation left unset is the engine's 1/d² (its clamp bounds the spike at d → 0)
    for prefix, law in (("atten", config.atten_static), ("atten_dynamic", config.atten_dynamic)):
        if law is not None:
            props.update({f"{prefix}_{k}": v for k, v in zip("abc", law)})
    props.update(extra)
    integrator = _integrator(config, **props) if type == "lightcuts" else \
        load_dict({"type": type, **props})
    # Set after load: the light set comes from use_lights, so `vpls` is 0 at load.
    integrator.indirect_only = True
    return integrator


class FrameRenderer:
    """Holds one loaded crowd scene (one per process); ``render(frame)`` is a pure function of
    the config and the frame number."""

    def __init__(self, config: CrowdConfig):
        self.config = c = config.validate()
        self.crowd = CrowdScene(c)
        self.scene = self.crowd.scene
        self.motion = c.motion()
        self.trajectory = simulate(c.agents, self.crowd.region, self.crowd.radius, self.motion,
                                   c.seed, c.frames, self.crowd.walkable)
        #: (F, N) each agent's walk-cycle phase: its bob and its cycle's mesh
        self.phase = walk_cycle(self.trajectory.position, self.crowd.radius, c.seed)
        layout = self.crowd.layout
        rigid = np.array([m.cycle is None for m in layout.models])[layout.model]
        #: (F, N) each agent's height above the floor: the bob of a rigid agent (a walk
        #: cycle's meshes move on their own)
        self.lift = bob(self.phase, c.bob * self.crowd.radius) * rigid
        #: (F, N) the way each agent faces: its direction of motion, smoothed
        self.facing = facing(self.trajectory.heading, c.turn_smoothing)
        self.direct = _integrator(c, threshold=c.threshold, gather_points=c.gather_points)
        self._build_direct_lights()
        self.indirect = indirect_integrator(
            c, threshold=c.t_min if c.threshold_map else c.threshold,
            representative="brightest" if c.stable else "random", criterion=c.criterion)
        self.candidates = CrowdCandidates(layout, c.candidates, c.seed) if c.stable else None

    def _build_direct_lights(self) -> None:
        """The direct light set and its tree, for the emitters where they stand now (built
        once, and again only for a frame whose moving lights stand elsewhere)."""
        c = self.config
        self.direct_lights = light_set_from_scene(self.scene, c.area_samples, c.env_samples,
                                                  c.seed)
        self.direct.use_lights(self.scene, self.direct_lights)

    @staticmethod
    def check(config: CrowdConfig) -> list[str]:
        """Loads and checks the inputs (scene, camera, region, agent mesh) and returns the
        crowd's warnings: the parent of parallel workers calls it, so that a bad input is one
        line before any worker starts."""
        return CrowdScene(config.validate()).warnings

    @property
    def warnings(self) -> list[str]:
        return self.crowd.warnings

    def pose(self, frame: int):
        """The arguments of crowd.scene.CrowdScene.pose for ``frame``."""
        return self.trajectory.position[frame], self.facing[frame], self.lift[frame], \
            self.phase[frame]

    def render(self, frame: int) -> FrameResult:
        c = self.config
        if not 0 <= frame < c.frames:
            raise ValueError(f"crowd: frame {frame} is outside [0, {c.frames - 1}]")
        seconds = {}
        clock = time.perf_counter

        t = clock()
        self.crowd.pose(*self.pose(frame))
        self.crowd.set_camera(frame)
        if self.crowd.lights.place(frame):
            self._build_direct_lights()
        seconds["geometry"] = clock() - t

        t = clock()
        seed = pixel_seed(c.seed)
        direct, direct_stats = self._render(self.direct, seed, c.direct_spp)
        seconds["direct"] = clock() - t

        t = clock()
        vpls = self.vpls(frame)
        seconds["vpls"] = clock() - t

        t = clock()
        tmap = self.threshold_map(frame)
        seconds["map"] = clock() - t

        t = clock()
        indirect, indirect_stats = self.render_indirect(vpls, tmap.threshold, seed)
        seconds["indirect"] = clock() - t

        t = clock()
        rgb = direct + indirect
        if c.mlaa and c.direct_spp * c.gather_points == 1:
            rgb = mlaa(rgb)
        seconds["mlaa"] = clock() - t

        # per camera sample of each pass, both passes together
        cut = direct_stats["cut_size"] / c.direct_spp + indirect_stats["cut_size"] / c.spp
        rays = direct_stats["shadow_rays"] + indirect_stats["shadow_rays"]
        stats = {**seconds, "vpls_static": len(vpls[Kind.VPL]),
                 "vpls_dynamic": len(vpls[Kind.VPL_DYNAMIC]),
                 "mean_cut_size": float(cut.mean()),
                 "shadow_rays_per_pixel": float(rays.sum() / (c.width * c.height))}
        layers = {"direct": direct, "indirect": indirect, "threshold": tmap.threshold,
                  "cut_size": cut.astype(np.float32), "shadow_rays": rays.astype(np.float32)}
        return FrameResult(frame, rgb.astype(np.float32), layers, stats)

    # -- stages ------------------------------------------------------------------------------
    def vpls(self, frame: int) -> dict:
        """Stage 3: the frame's VPLs by kind (static / on agents; agents posed for ``frame``)."""
        c = self.config
        seed = c.seed if c.stable else frame_seed(c.seed, frame) ^ 0x9E3779B9
        return frame_vpls(self.scene, self.crowd.agents_shape, self.direct_lights,
                          self.candidates, self.crowd.posed, self.crowd.radius, c.vpls,
                          c.vpl_max_depth, seed)

    def threshold_map(self, frame: int) -> ThresholdMap:
        """Stage 4: the per-pixel thresholds of the indirect pass (agents posed for ``frame``)."""
        c = self.config
        if not c.threshold_map:
            shape = (c.height, c.width)
            zeros = np.zeros(shape, np.float32)
            return ThresholdMap(np.full(shape, c.threshold, np.float32), zeros, zeros, zeros)
        return threshold_map(self.scene, self.scene.sensors()[0], self.crowd.agents_shape,
                             self.crowd.agent_of, self.trajectory.velocity[frame],
                             self.motion.speed_limits(self.crowd.region, self.crowd.radius)[1],
                             feelers=c.feelers,
                             d_max=c.feeler_reach(self.crowd.radius), w_depth=c.w_depth,
                             w_motion=c.w_motion, t_min=c.t_min, t_max=c.t_max)

    def render_indirect(self, vpls: dict, thresholds: np.ndarray | None, seed: int,
                        integrator=None):
        """Stage 5: indirect light from ``vpls`` (black where there are none)."""
        integrator = integrator or self.indirect
        groups = {k: g for k, g in vpls.items() if len(g)}
        c = self.config
        if not groups:
            zero = np.zeros((c.height, c.width), np.float32)
            return np.zeros((c.height, c.width, 3), np.float32), \
                {name: zero for name in integrator.STATS_AOVS}
        lights = LightSet(groups, self.direct_lights.emitters, self.direct_lights.scene_bbox)
        integrator.use_lights(self.scene, lights)
        if hasattr(integrator, "set_threshold_map"):
            integrator.set_threshold_map(thresholds)
        return self._render(integrator, seed)

    def _render(self, integrator, seed: int, spp: int | None = None):
        """RGB and the per-pixel statistics (totals over the pixel's samples) by name;
        ``spp`` defaults to the config's."""
        spp = spp or self.config.spp
        img = np.array(lightcuts.render(self.scene, integrator=integrator, seed=seed,
                                        spp=spp), np.float32)
        stats = {name: img[..., 3 + i] * spp
                 for i, name in enumerate(integrator.STATS_AOVS)}
        return img[..., :3], stats
