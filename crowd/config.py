"""The parameters of a crowd animation, validated before any frame is rendered.

One frozen, picklable :class:`CrowdConfig` describes a whole animation (scene, agents, motion,
lighting, threshold map, output options); every frame is a pure function of it and the frame
number, which is what lets frames render in any order, on any worker, bit for bit alike.
"""
from __future__ import annotations

import dataclasses
import math
import os

from lightcuts.cut.refine import CRITERIA
from lightcuts.params import Params

from . import agents, camera, lights
from .motion import BASES, MotionParams

#: fraction of the region covered by the agents' discs when ``agent_radius`` is automatic:
#: AUTO_COVERAGE up to AUTO_AGENTS agents, then growing as √(agents / AUTO_AGENTS) up to
#: MAX_AUTO_COVERAGE (at 225 agents), so that a big crowd is dense rather than made of specks
#: (1,000 agents in the default box: radius 0.020 rather than 0.012); 30% of discs stays under
#: the placement's packing limit (squares of side 2r on half the area: 39% of discs)
AUTO_COVERAGE, AUTO_AGENTS, MAX_AUTO_COVERAGE = 0.12, 36, 0.3
#: agents narrower than this many pixels (at the region's centre) are warned about
MIN_AGENT_PIXELS = 3.0
#: the feelers' default reach, in agent radii: a few neighbours deep into the crowd
FEELER_RADII = 8.0
#: ``lightcuts animate --low-flicker``: 4× the light paths with the clamp halved (each VPL
#: carries a quarter of the flux), a cut allowed to grow to 4,000 nodes, and a direct pass on
#: an 8×8 grid. On the default box the frame's error flicker against per-frame `path`
#: references falls 3.0× (128²) to 3.9× (64²) from the 1-spp frame, where the defaults reach
#: 2.5–2.9×, at about 4× a default frame's CPU (docs/benchmarks.md, the crowd's error flicker)
LOW_FLICKER = {"vpls": 16000, "clamp": 0.005, "max_cut": 4000, "direct_spp": 64}


@dataclasses.dataclass(frozen=True)
class CrowdConfig:
    #: environment: a Mitsuba XML scene, or None for the built-in Cornell box
    scene: str | None = None
    #: the ground shape whose bounding box (in the ground plane) is the agents' region: its
    #: id, its index in the scene's shapes or its mesh file name; None: the shape with id
    #: ``floor``, else the largest upward-facing surface (crowd/ground.py)
    region: str | None = None
    #: the scene's up axis, "y" or "z"; None: the axis of the camera's up vector
    up: str | None = None
    #: agents avoid what stands on the ground within their height (crowd/walkable.py)
    obstacles: bool = True
    agents: int = 36
    #: the agent models (None: a cube), comma-separated: each an OBJ/PLY file, or a walk
    #: cycle (a folder of meshes or a pattern like walk_%02d.obj; crowd/agents.py), scaled so
    #: that the footprint radius is ``agent_radius``, standing on the floor
    agent_mesh: str | None = None
    #: every agent model this tall, in world units (None: from ``agent_radius``); the radius
    #: then follows from the widest model
    agent_height: float | None = None
    #: the agent mesh's up axis as the file stores it, "y" or "z"
    agent_up: str = "y"
    #: each agent one of crowd.scene.PALETTE's albedos (False: one albedo for all)
    palette: bool = True
    #: None: automatic, from the free area of the region and the count (AUTO_COVERAGE)
    agent_radius: float | None = None
    #: how much of its previous facing an agent keeps per frame, turning towards its direction
    #: of motion (0: it faces its velocity exactly and jitters with it)
    turn_smoothing: float = 0.6
    #: None: the scene's camera; else look-at keyframes (frame, ox, oy, oz, tx, ty, tz), two or
    #: more, interpolated (crowd/camera.py)
    camera_path: tuple[tuple[float, ...], ...] | None = None
    #: None: the scene's lights stand still; else (emitter id or index, keyframes (frame, x,
    #: y, z) of its centre) pairs (crowd/lights.py)
    light_paths: tuple[tuple[str, tuple[tuple[float, ...], ...]], ...] | None = None
    frames: int = 24
    fps: float = 24.0
    width: int = 256
    height: int = 256
    spp: int = 1
    #: camera samples per pixel of the direct pass (the indirect pass takes ``spp``), a grid
    #: over the pixel like ``spp``'s: agents' silhouettes and contact shadows are sharp in
    #: direct light, and their pixels' coverage is what flickered most as agents moved
    #: (benchmarks/crowd_pipeline.py, error_flicker)
    direct_spp: int = 16
    #: gather points per camera sample of the direct pass (lightcuts' ``gather_points``,
    #: multidimensional lightcuts: one cut shared by a sample's points over the pixel)
    gather_points: int = 1
    seed: int = 0
    # motion: crowd.motion.MotionParams' fields, defaults and checks
    random_weight: float = MotionParams.random_weight
    separation: float = MotionParams.separation
    alignment: float = MotionParams.alignment
    cohesion: float = MotionParams.cohesion
    neighbours: int = MotionParams.neighbours
    #: the walk cycle's bob, in agent radii (0: agents glide); its rate follows each agent's
    #: speed (crowd.motion.walk_cycle)
    bob: float = 0.1
    #: units per second; None: crowd.motion's default for the region and agent size
    max_speed: float | None = MotionParams.max_speed
    # lighting
    area_samples: int = 4096
    env_samples: int = 4096
    vpls: int = 4000
    vpl_max_depth: int = 4
    threshold: float = 0.02  # direct light
    max_cut: int = 1000
    #: the indirect pass's stopping criterion (lightcuts' ``criterion``): "rms" also bounds
    #: the root-sum-square of the VPL clusters' bounds, so that the indirect layer alone meets
    #: the error criterion (and flickers less); "max", Walter et al.'s per-cluster rule alone,
    #: still meets it on the whole frame at ~40% of the rays (README, "The crowd pipeline")
    criterion: str = "rms"
    #: temporally stable VPLs (candidates on agents) and brightest representatives
    stable: bool = True
    candidates: int = 4  # candidate VPL positions per face group of an agent
    #: VPL distance attenuation of static VPLs. None: the physical 1/d² with the ``clamp`` (the
    #: engine's default, as still frames use: matches a path-traced reference); (a, b, c): the
    #: thesis' 1/(1 + a + b·d + c·d²) (its §4.2.1, fig. 25), whose deviation from 1/d² depends
    #: on the scene's scale ((0, 0, 1) halves the default box's indirect light). The VPLs on
    #: agents follow ``atten_dynamic``, None: the same law as the static ones'.
    atten_static: tuple[float, float, float] | None = None
    atten_dynamic: tuple[float, float, float] | None = None
    clamp: float = 0.01
    # threshold map (feeler rays)
    threshold_map: bool = True
    #: the indirect pass's thresholds: t_min where nothing hides errors, up to t_max deep
    #: inside a moving crowd; half the thesis' 2%–8%, which left the cut's error changing
    #: from frame to frame (benchmarks/crowd_pipeline.py, error_flicker: −13% to −21%)
    t_min: float = 0.01
    t_max: float = 0.04
    feelers: int = 13
    #: the feelers' reach; None: FEELER_RADII agent radii
    feeler_distance: float | None = None
    w_depth: float = 1.0
    w_motion: float = 1.0
    # post-process
    #: morphological antialiasing of frames whose direct pass takes one sample per pixel
    #: (``direct_spp`` = ``gather_points`` = 1); a supersampled frame's edges are resolved
    #: already, and MLAA's blend there added error (benchmarks/crowd_pipeline.py,
    #: error_flicker)
    mlaa: bool = True

    def validate(self) -> "CrowdConfig":
        """Raises ValueError naming the first bad parameter (files: FileNotFoundError)."""
        def fail(name, allowed):
            raise ValueError(f"crowd: parameter '{name}' = {getattr(self, name)!r} is invalid; "
                             f"allowed: {allowed}")

        if self.scene is not None and not os.path.isfile(self.scene):
            raise FileNotFoundError(f"crowd: scene not found: {self.scene}")
        if self.agent_mesh is not None:
            agents.specs(self.agent_mesh)
        # One validator and, for the parameters the engine takes too, the engine's limits.
        p = Params(dataclasses.asdict(self), "crowd")
        ints = {"agents": (1, 100_000), "frames": (1, 1_000_000), "width": (1, 16384),
                "height": (1, 16384), "spp": (1, 4096), "direct_spp": (1, 4096),
                "gather_points": (1, 64), "neighbours": (1, 64),
                "candidates": (1, 64), "feelers": (1, 256)}
        for name, (lo, hi) in ints.items():
            p.int(name, None, lo, hi)
        # the camera's sampler is a grid (crowd.scene): n × n samples per pixel
        for name, n in (("spp", self.spp), ("direct_spp", self.direct_spp * self.gather_points)):
            if math.isqrt(n) ** 2 != n:
                what = name if name == "spp" else "direct_spp × gather_points"
                raise ValueError(f"crowd: {what} = {n} is not a square; allowed: 1, 4, 9, "
                                 "16, … (samples on an n × n grid over the pixel)")
        for name in ("seed", "area_samples", "env_samples", "vpls", "vpl_max_depth", "max_cut"):
            p.int(name, None)
        for name in ("agent_radius", "agent_height", "feeler_distance"):  # None: automatic
            if getattr(self, name) is not None:
                p.float(name, None, 0.0, lo_open=True)
        if self.agent_radius is not None and self.agent_height is not None:
            raise ValueError("crowd: agent_radius and agent_height are both set; allowed: one "
                             "of them (the height sets the radius)")
        p.float("turn_smoothing", None, 0.0, 0.99)
        p.float("fps", None, 0.0, lo_open=True)
        for name in ("threshold", "clamp"):
            p.float(name, None)
        p.float("bob", None, 0.0, 1.0)
        for name in ("t_min", "t_max", "w_depth", "w_motion"):
            p.float(name, None, 0.0)
        p.choice("criterion", None, CRITERIA)
        if self.up is not None:
            p.choice("up", None, tuple(BASES))
        p.choice("agent_up", None, tuple(BASES))
        if self.t_min > self.t_max:
            raise ValueError(f"crowd: t_min = {self.t_min} is larger than t_max = {self.t_max}; "
                             "allowed: t_min <= t_max")
        for name in ("atten_static", "atten_dynamic"):
            v = getattr(self, name)
            if v is not None and (len(v) != 3 or
                                  not all(math.isfinite(c) and c >= 0 for c in v)):
                fail(name, "none (1/d²) or three finite numbers >= 0 (a, b, c of "
                           "1/(1 + a + b·d + c·d²))")
        if self.camera_path is not None:
            camera.check(self.camera_path)
        if self.light_paths is not None:
            lights.check(self.light_paths)
        try:
            self.motion()
        except ValueError as e:
            raise ValueError(f"crowd: {e}") from None
        return self

    def motion(self) -> MotionParams:
        """The motion model's parameters (validated there)."""
        return MotionParams(random_weight=self.random_weight, separation=self.separation,
                            alignment=self.alignment, cohesion=self.cohesion,
                            neighbours=self.neighbours, max_speed=self.max_speed,
                            dt=1.0 / self.fps)

    def feeler_reach(self, radius: float) -> float:
        return float(self.feeler_distance or FEELER_RADII * radius)

    def radius_for(self, region_area: float) -> float:
        """The agents' footprint radius in a region of this area."""
        if self.agent_radius is not None:
            return float(self.agent_radius)
        coverage = AUTO_COVERAGE * max(1.0, math.sqrt(self.agents / AUTO_AGENTS))
        coverage = min(coverage, MAX_AUTO_COVERAGE)
        return math.sqrt(coverage * region_area / (math.pi * self.agents))
