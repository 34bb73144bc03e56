"""Crowd scenes: N agents in a static Mitsuba scene (thesis ch. 2).

The environment is any Mitsuba XML scene (the built-in one is ``scenes/crowd_box.xml``, the
thesis' Cornell box), its ground and furniture found by crowd/ground.py; the agents are one or
more OBJ/PLY meshes or walk cycles (crowd/agents.py; the built-in one a cube), scaled so that
their footprint radius is the motion model's agent radius (or to ``agent_height``), standing on
the region's floor, each agent with its own albedo. All agents are one Mitsuba mesh
(``crowd_agents``; crowd.agents.Layout says which triangles are whose). A frame moves them
by writing that mesh's vertex positions through ``mi.traverse`` — one parameter, one
acceleration-structure update per frame, never a scene reload
(``benchmarks/crowd_pipeline.py``'s geometry section measures this against one instance per
agent).
"""
from __future__ import annotations

import dataclasses
import os

import mitsuba as mi
import numpy as np

import lightcuts

from . import camera, ground, lights
from .agents import AgentMesh, Layout, choose_models, specs
from .config import MIN_AGENT_PIXELS, CrowdConfig
from .motion import Region

BUILTIN_SCENE = os.path.join(os.path.dirname(__file__), os.pardir, "scenes", "crowd_box.xml")
AGENTS_ID = "crowd_agents"
#: diffuse reflectance of the agents without a palette
AGENT_ALBEDO = (0.75, 0.55, 0.3)
#: the agents' albedos with ``palette`` (linear RGB): muted clothing colours, none darker
#: than 0.1 or brighter than 0.75 in any channel, so that every agent reflects light
PALETTE = ((0.75, 0.55, 0.3), (0.2, 0.3, 0.6), (0.6, 0.15, 0.12), (0.25, 0.45, 0.2),
           (0.7, 0.7, 0.65), (0.35, 0.25, 0.4))
_STREAM_PALETTE = 21


def agent_transforms(position, heading, radius, region: Region, lift=None):
    """(N, 3, 3) world rotations (about the ground frame's up axis by the heading) times
    ``radius``, and (N, 3) world offsets (on the region's floor)."""
    c, s = np.cos(heading), np.sin(heading)
    n = len(heading)
    rot = np.zeros((n, 3, 3))
    # Local +z (the agent's front) turns to (sin h, 0, cos h): heading = atan2(vx, vz).
    rot[:, 0, 0], rot[:, 0, 2] = c, s
    rot[:, 1, 1] = 1.0
    rot[:, 2, 0], rot[:, 2, 2] = -s, c
    height = region.y + (0.0 if lift is None else np.asarray(lift, np.float64))
    offset = np.stack([position[:, 0], np.broadcast_to(height, n), position[:, 1]], -1)
    basis = region.basis
    return np.einsum("ij,njk->nik", basis, rot) * radius, offset @ basis.T


@dataclasses.dataclass
class Environment:
    """What a crowd needs from its inputs, each checked with a one-line error: the scene (its
    perspective camera), the ground region in the ground frame, the agent mesh."""

    scene: object  # mi.Scene, without the agents
    region: Region
    #: the agent models (crowd.agents), one or more
    models: list

    @classmethod
    def load(cls, config: CrowdConfig) -> "Environment":
        path = os.path.normpath(config.scene or BUILTIN_SCENE)
        try:
            base = lightcuts.load_file(path, optimize=False)
        except RuntimeError as e:
            raise ValueError(f"crowd: scene {path} could not be read: {_one_line(e)}") from None
        if not base.sensors():
            raise ValueError(f"crowd: scene {path} has no sensor")
        if not base.emitters():
            raise ValueError(f"crowd: scene {path} has no emitter: nothing lights the crowd")
        _check_camera(base.sensors()[0])
        up = config.up or ground.detect_up(base.sensors()[0])
        index = ground.ground_index(base, config.region, up, path)
        shape = base.shapes()[index]
        region = ground.region_of(shape, up, repr(config.region or shape.id() or index))
        models = [AgentMesh.load_model(spec, config.agent_up)
                  for spec in specs(config.agent_mesh)] if config.agent_mesh \
            else [AgentMesh.cube()]
        return cls(base, region, models)


def _one_line(e: Exception) -> str:
    return " ".join(str(e).split())


def _check_camera(sensor) -> None:
    if "x_fov" not in mi.traverse(sensor):
        raise ValueError(f"crowd: the scene's sensor is a {sensor.class_name()}; the crowd "
                         "renderer needs a perspective camera")


class CrowdScene:
    """The environment plus the agents' mesh, loaded once; :meth:`pose` moves the agents."""

    def __init__(self, config: CrowdConfig):
        self.config = config
        env = Environment.load(config)
        base, self.region, models = env.scene, env.region, env.models
        w, d = self.region.size
        if config.agent_height is not None:
            # every model as tall as asked; the motion model's radius is the widest footprint
            scale = [config.agent_height / m.height for m in models]
            self.radius = max(scale)
            models = [m.scaled(s / self.radius) for m, s in zip(models, scale)]
        else:
            self.radius = config.radius_for(w * d)
        #: each agent's model (an index into ``models``), drawn with the seed
        self.layout = Layout(models, choose_models(config.agents, len(models), config.seed))
        self.models, self.agent = models, models[0]
        height = max(m.height for m in models)
        self.walkable = None
        if config.obstacles:
            grid = ground.occupancy(base, self.region, self.radius, height * self.radius)
            if grid.blocked.all():
                raise ValueError(f"crowd: region {self.region}: no free ground (something "
                                 "stands within the agents' height everywhere, or no ground "
                                 "under the region's box); choose another --region or "
                                 "-P obstacles=false")
            if grid.blocked.any() and config.agent_height is None:
                # the radius for the free area; the grid found for the taller agents of the
                # whole area's radius stays conservative
                self.radius = config.radius_for(w * d * grid.free_fraction)
                self.walkable = grid.prepare(self.radius)
        n, layout = config.agents, self.layout
        mesh = mi.Mesh(AGENTS_ID, layout.vertex_count, len(layout.faces))
        params = mi.traverse(mesh)
        params["faces"] = mi.UInt32(layout.faces.astype(np.uint32).ravel())
        params.update()
        moving = self._moving_lights(base, config)  # names first: loading renames the shapes
        content = {"type": "scene", "sensor": self._sensor(base.sensors()[0]),
                   AGENTS_ID: mesh}
        for i, shape in enumerate(base.shapes()):
            content[f"shape_{i}"] = shape
        for i, emitter in enumerate(base.emitters()):
            if emitter.get_shape() is None:
                content[f"emitter_{i}"] = emitter
        if config.palette:
            # each agent's diffuse albedo: one of PALETTE's, drawn with the seed
            rng = np.random.default_rng(np.random.SeedSequence([config.seed, _STREAM_PALETTE]))
            self.albedo = np.array(PALETTE)[rng.integers(0, len(PALETTE), n)]
            mesh.add_attribute("vertex_color", 3, mi.Float(np.repeat(
                self.albedo, np.diff(layout.vertex_start), axis=0).astype(np.float32).ravel()))
            reflectance = {"type": "mesh_attribute", "name": "vertex_color"}
        else:
            self.albedo = np.tile(AGENT_ALBEDO, (n, 1))
            reflectance = {"type": "rgb", "value": list(AGENT_ALBEDO)}
        mesh.set_bsdf(mi.load_dict({"type": "diffuse", "reflectance": reflectance}))
        self.scene = mi.load_dict(content, parallel=False, optimize=False)
        self.agents_shape = next(s for s in self.scene.shapes() if s.id() == AGENTS_ID)
        self.params = mi.traverse(self.scene)
        self._key = f"{AGENTS_ID}.vertex_positions"
        self.lights = lights.MovingLights(self.params, moving)
        px = self.agent_pixels()
        #: one-line warnings about the crowd as configured (crowd/animate.py shows them)
        self.warnings = [] if px >= MIN_AGENT_PIXELS else [
            f"crowd: agents are {px:.1f} pixels wide at the region's centre (radius "
            f"{self.radius:.3g}, {n} agents, {config.width}x{config.height}), under "
            f"{MIN_AGENT_PIXELS:g}: raise --res, lower --agents or set -P agent_radius"]

    @staticmethod
    def _moving_lights(base, config) -> list:
        """(emitter, its object id in the crowd scene, keyframes) of ``config.light_paths``."""
        moved = []
        shapes = base.shapes()
        for name, path in config.light_paths or ():
            i = lights.emitter_index(base.emitters(), name, config.scene or BUILTIN_SCENE)
            emitter = base.emitters()[i]
            shape = emitter.get_shape()
            key = f"emitter_{i}" if shape is None else \
                f"shape_{next(j for j, s in enumerate(shapes) if s == shape)}"
            moved.append((emitter, key, path))
        return moved

    def agent_pixels(self) -> float:
        """An agent's width (2 radii) in pixels at the region's centre (inf behind the camera)."""
        sensor = self.scene.sensors()[0]
        m = np.array(sensor.world_transform().matrix).reshape(4, 4)
        r = self.region
        centre = r.basis @ [0.5 * (r.x0 + r.x1), r.y, 0.5 * (r.z0 + r.z1)]
        depth = float(np.dot(centre - m[:3, 3], m[:3, 2] / np.linalg.norm(m[:3, 2])))
        if depth <= 0:
            return np.inf
        fov = np.radians(float(mi.traverse(sensor)["x_fov"][0]))
        return 2 * self.radius * self.config.width / (2 * depth * np.tan(0.5 * fov))

    def _sensor(self, sensor):
        p = mi.traverse(sensor)
        c = self.config
        self._camera_up = np.array(p["to_world"].matrix).reshape(4, 4)[:3, 1]
        return {"type": "perspective", "fov": float(p["x_fov"][0]), "fov_axis": "x",
                "to_world": mi.ScalarTransform4f(np.array(p["to_world"].matrix)[..., 0]),
                # a fixed pattern, the same in every frame: a regular grid of spp points over
                # the pixel (one sample: the pixel's centre, where the threshold map looks)
                "sampler": {"type": "stratified", "sample_count": c.spp, "jitter": False},
                "film": {"type": "hdrfilm", "width": c.width, "height": c.height,
                         "rfilter": {"type": "box"}, "pixel_format": "rgb"}}

    def reference_sensor(self):
        """The camera as it stands now with an independent sampler, for path-traced
        references: Mitsuba's ``path`` on the crowd's grid pattern would draw every one of
        its dimensions from a lattice."""
        spec = self._sensor(self.scene.sensors()[0])
        spec["sampler"] = {"type": "independent"}
        return mi.load_dict(spec)

    def vertices(self, position, heading, lift=None, phase=None) -> np.ndarray:
        """World vertex positions (all agents', (V, 3)) at these poses."""
        rot, offset = agent_transforms(position, heading, self.radius, self.region, lift)
        return self.layout.vertices(rot, offset, phase)

    def pose(self, position, heading, lift=None, phase=None) -> None:
        """Moves the agents (one vertex upload, one acceleration-structure update); ``lift``:
        each agent's height above the floor (the walk cycle's bob), default 0; ``phase``:
        the walk-cycle phase that picks a cycle's mesh. ``posed`` keeps the world vertices."""
        self.posed = self.vertices(position, heading, lift, phase)
        self.params[self._key] = mi.Float(self.posed.astype(np.float32).ravel())
        self.params.update()

    def set_camera(self, frame: int) -> None:
        """The camera of ``frame`` along the config's camera path (none: the scene's)."""
        if self.config.camera_path is None:
            return
        sensor = self.scene.sensors()[0]
        params = mi.traverse(sensor)
        origin, target = camera.look_at(self.config.camera_path, frame)
        params["to_world"] = mi.ScalarTransform4f().look_at(
            origin=mi.ScalarPoint3f(origin), target=mi.ScalarPoint3f(target),
            up=mi.ScalarVector3f(self._camera_up))
        params.update()

    def agent_of(self, prim_index) -> np.ndarray:
        """Agent index of triangles of the agents' mesh."""
        return self.layout.agent_of(prim_index)
