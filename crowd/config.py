"""The parameters of a crowd animation, validated before any frame is rendered.

One frozen, picklable :class:`CrowdConfig` describes a whole animation (scene, agents, motion,
lighting, threshold map, output options); every frame is a pure function of it and the frame
number, which is what lets frames render in any order, on any worker, bit for bit alike.
"""
from __future__ import annotations

import dataclasses
import math
import os

#: fraction of the region covered by the agents' discs when ``agent_radius`` is automatic
AUTO_COVERAGE = 0.12
#: the feelers' default reach, in agent radii: a few neighbours deep into the crowd
FEELER_RADII = 8.0


@dataclasses.dataclass(frozen=True)
class CrowdConfig:
    #: environment: a Mitsuba XML scene, or None for the built-in Cornell box
    scene: str | None = None
    #: shape id whose bounding box (projected on the floor) is the agents' region; None: the
    #: built-in box's floor, or the whole scene's floor for an XML scene
    region: str | None = None
    agents: int = 36
    #: OBJ/PLY mesh of one agent (None: a cube); scaled so that its footprint radius is
    #: ``agent_radius``, standing on the floor
    agent_mesh: str | None = None
    #: None: the agents' discs cover AUTO_COVERAGE of the region whatever their number
    agent_radius: float | None = None
    frames: int = 24
    fps: float = 24.0
    width: int = 256
    height: int = 256
    spp: int = 1
    seed: int = 0
    # motion (crowd.motion.MotionParams)
    random_weight: float = 0.3
    separation: float = 1.5
    alignment: float = 1.0
    cohesion: float = 0.5
    neighbours: int = 6
    #: units per second; None: crowd.motion's default for the region and agent size
    max_speed: float | None = None
    # lighting
    area_samples: int = 4096
    env_samples: int = 4096
    vpls: int = 4000
    vpl_max_depth: int = 4
    threshold: float = 0.02  # direct light
    max_cut: int = 1000
    #: temporally stable VPLs (candidates on agents) and brightest representatives
    stable: bool = True
    candidates: int = 4  # candidate VPL positions per face group of an agent
    atten_static: tuple[float, float, float] = (0.0, 0.0, 1.0)
    atten_dynamic: tuple[float, float, float] = (0.0, 0.0, 1.0)
    clamp: float = 0.01
    # threshold map (feeler rays)
    threshold_map: bool = True
    #: the indirect pass's thresholds: t_min where nothing hides errors (the uniform 2% of
    #: Lightcuts), up to t_max deep inside a moving crowd
    t_min: float = 0.02
    t_max: float = 0.08
    feelers: int = 13
    #: the feelers' reach; None: FEELER_RADII agent radii
    feeler_distance: float | None = None
    w_depth: float = 1.0
    w_motion: float = 1.0
    # post-process
    mlaa: bool = True

    def validate(self) -> "CrowdConfig":
        """Raises ValueError naming the first bad parameter (files: FileNotFoundError)."""
        def fail(name, allowed):
            raise ValueError(f"crowd: parameter '{name}' = {getattr(self, name)!r} is invalid; "
                             f"allowed: {allowed}")

        for name in ("scene", "agent_mesh"):
            path = getattr(self, name)
            if path is not None and not os.path.isfile(path):
                raise FileNotFoundError(f"crowd: {name} not found: {path}")
        ints = {"agents": (1, 100_000), "frames": (1, 1_000_000), "width": (1, 16384),
                "height": (1, 16384), "spp": (1, 4096), "seed": (0, 2**32 - 1),
                "neighbours": (1, 64), "area_samples": (1, 1 << 24), "env_samples": (1, 1 << 24),
                "vpls": (0, 1 << 22), "vpl_max_depth": (1, 64), "max_cut": (1, 16384),
                "candidates": (1, 64), "feelers": (1, 256)}
        for name, (lo, hi) in ints.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                fail(name, f"an integer in [{lo}, {hi}]")
        if self.agent_radius is not None and (isinstance(self.agent_radius, bool) or not (
                isinstance(self.agent_radius, (int, float)) and math.isfinite(self.agent_radius)
                and self.agent_radius > 0)):
            fail("agent_radius", "a finite number > 0, or none (automatic)")
        if self.max_speed is not None and not (isinstance(self.max_speed, (int, float)) and
                                               math.isfinite(self.max_speed) and
                                               self.max_speed > 0):
            fail("max_speed", "a finite number > 0, or none (automatic)")
        floats = {"fps": (0.0, True),
                  "separation": (0.0, False), "alignment": (0.0, False),
                  "cohesion": (0.0, False), "threshold": (0.0, False),
                  "t_min": (0.0, False), "t_max": (0.0, False),
                  "w_depth": (0.0, False),
                  "w_motion": (0.0, False), "clamp": (0.0, False)}
        for name, (lo, open_) in floats.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v < lo or (open_ and v == lo):
                fail(name, f"a finite number {'>' if open_ else '>='} {lo}")
        if self.feeler_distance is not None and not (
                isinstance(self.feeler_distance, (int, float)) and
                math.isfinite(self.feeler_distance) and self.feeler_distance > 0):
            fail("feeler_distance", "a finite number > 0, or none (automatic)")
        if not 0.0 <= self.random_weight <= 1.0:
            fail("random_weight", "[0, 1]")
        if self.clamp > 1.0:
            fail("clamp", "[0, 1]")
        if self.t_min > self.t_max:
            raise ValueError(f"crowd: t_min = {self.t_min} is larger than t_max = {self.t_max}; "
                             "allowed: t_min <= t_max")
        for name in ("atten_static", "atten_dynamic"):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(c) and c >= 0 for c in v):
                fail(name, "three finite numbers >= 0 (a, b, c of 1/(1 + a + b·d + c·d²))")
        return self

    def feeler_reach(self, radius: float) -> float:
        return float(self.feeler_distance or FEELER_RADII * radius)

    def radius_for(self, region_area: float) -> float:
        """The agents' footprint radius in a region of this area."""
        if self.agent_radius is not None:
            return float(self.agent_radius)
        return math.sqrt(AUTO_COVERAGE * region_area / (math.pi * self.agents))
