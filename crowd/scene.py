"""Crowd scenes: N agents in a static Mitsuba scene (thesis ch. 2).

The environment is any Mitsuba XML scene (the built-in one is ``scenes/crowd_box.xml``, the
thesis' Cornell box), its ground and furniture found by crowd/ground.py; the agent is any
OBJ/PLY mesh (the built-in one a cube), scaled so that its footprint radius is the motion
model's agent radius and standing on the region's floor, each agent with its own albedo.
All agents are one Mitsuba mesh (``crowd_agents``): triangle ``t`` belongs to agent
``t // faces_per_agent``. A frame moves them by writing that mesh's vertex positions through
``mi.traverse`` — one parameter, one acceleration-structure update per frame, never a scene
reload (``benchmarks/crowd_pipeline.py``'s geometry section measures this against one
instance per agent).
"""
from __future__ import annotations

import dataclasses
import os

import mitsuba as mi
import numpy as np

import lightcuts
from lightcuts.scene import load_dict

from . import camera, ground
from .config import MIN_AGENT_PIXELS, CrowdConfig
from .motion import BASES, Region

BUILTIN_SCENE = os.path.join(os.path.dirname(__file__), os.pardir, "scenes", "crowd_box.xml")
AGENTS_ID = "crowd_agents"
#: diffuse reflectance of the agents without a palette
AGENT_ALBEDO = (0.75, 0.55, 0.3)
#: the agents' albedos with ``palette`` (linear RGB): muted clothing colours, none darker
#: than 0.1 or brighter than 0.75 in any channel, so that every agent reflects light
PALETTE = ((0.75, 0.55, 0.3), (0.2, 0.3, 0.6), (0.6, 0.15, 0.12), (0.25, 0.45, 0.2),
           (0.7, 0.7, 0.65), (0.35, 0.25, 0.4))
_STREAM_PALETTE = 21


@dataclasses.dataclass
class AgentMesh:
    """One agent in its local frame: footprint centred on the y axis, standing on y = 0,
    footprint radius 1 (scaled per crowd)."""

    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int64

    @classmethod
    def cube(cls, height: float = 1.6) -> "AgentMesh":
        """A box of footprint radius 1 (half-width 1/√2) and ``height`` (times the radius):
        four vertices per face, so that every face keeps its own flat normal."""
        verts, faces = [], []
        for axis in range(3):
            for sign in (-1.0, 1.0):
                u, w = [a for a in range(3) if a != axis]
                for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                    p = np.zeros(3)
                    p[axis], p[u], p[w] = sign, a, b
                    verts.append(p)
                base = len(verts) - 4
                faces += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
        v, f = np.array(verts), np.array(faces, np.int64)
        # Wind every triangle so that its normal points away from the centre.
        n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        inward = np.einsum("ij,ij->i", n, v[f].mean(1)) < 0
        f[inward] = f[inward][:, ::-1]
        v = v * [1 / np.sqrt(2.0), 0.5 * height, 1 / np.sqrt(2.0)] + [0, 0.5 * height, 0]
        return cls(v, f)

    @classmethod
    def load(cls, path: str, up: str = "y") -> "AgentMesh":
        """An OBJ or PLY file through Mitsuba's own loaders, its ``up`` axis ("y" or "z", as
        the file stores it) turned to the agent's up, normalised (see class doc)."""
        if not os.path.isfile(path):
            raise FileNotFoundError(f"crowd: agent mesh not found: {path}")
        ext = os.path.splitext(path)[1].lower()
        if ext not in (".obj", ".ply"):
            raise ValueError(f"crowd: agent mesh {path}: unsupported format {ext!r}; "
                             "allowed: .obj, .ply")
        try:
            mesh = load_dict({"type": ext[1:], "filename": os.path.abspath(path)})
        except RuntimeError as e:
            raise ValueError(f"crowd: agent mesh {path} could not be read: {e}") from None
        p = mi.traverse(mesh)
        v = np.array(p["vertex_positions"], np.float64).reshape(-1, 3)
        f = np.array(p["faces"], np.int64).reshape(-1, 3)
        # the ground frame's basis maps the agent's (x, y, z) to the file's axes
        return cls(v @ BASES[up], f).normalised(path)

    def normalised(self, name: str = "agent mesh") -> "AgentMesh":
        v, f = self.vertices, self.faces
        if len(f) == 0 or len(v) == 0:
            raise ValueError(f"crowd: {name} has no faces")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"crowd: {name} has non-finite vertex positions")
        area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]),
                                    axis=1)
        if not area.sum() > 0:
            raise ValueError(f"crowd: {name} has no faces of non-zero area")
        centre = 0.5 * (v.min(0) + v.max(0))
        v = v - [centre[0], v[:, 1].min(), centre[2]]
        radius = np.sqrt(v[:, 0] ** 2 + v[:, 2] ** 2).max()
        if not radius > 0:
            raise ValueError(f"crowd: {name} has no horizontal extent")
        return AgentMesh(v / radius, f)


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
    agent: AgentMesh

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
        agent = AgentMesh.load(config.agent_mesh, config.agent_up) if config.agent_mesh \
            else AgentMesh.cube()
        return cls(base, region, agent)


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
        base, self.region, self.agent = env.scene, env.region, env.agent
        w, d = self.region.size
        height = float(self.agent.vertices[:, 1].max())
        self.radius = config.radius_for(w * d)
        self.walkable = None
        if config.obstacles:
            grid = ground.occupancy(base, self.region, self.radius, height * self.radius)
            if grid.blocked.all():
                raise ValueError(f"crowd: region {self.region}: no free ground (something "
                                 "stands within the agents' height everywhere, or no ground "
                                 "under the region's box); choose another --region or "
                                 "-P obstacles=false")
            if grid.blocked.any():
                # the radius for the free area; the grid found for the taller agents of the
                # whole area's radius stays conservative
                self.radius = config.radius_for(w * d * grid.free_fraction)
                self.walkable = grid.prepare(self.radius)
        n, nv, nf = config.agents, len(self.agent.vertices), len(self.agent.faces)
        self.faces_per_agent = nf
        mesh = mi.Mesh(AGENTS_ID, n * nv, n * nf)
        params = mi.traverse(mesh)
        faces = self.agent.faces[None] + (np.arange(n) * nv)[:, None, None]
        params["faces"] = mi.UInt32(faces.astype(np.uint32).ravel())
        params.update()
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
            mesh.add_attribute("vertex_color", 3, mi.Float(
                np.repeat(self.albedo, nv, axis=0).astype(np.float32).ravel()))
            reflectance = {"type": "mesh_attribute", "name": "vertex_color"}
        else:
            self.albedo = np.tile(AGENT_ALBEDO, (n, 1))
            reflectance = {"type": "rgb", "value": list(AGENT_ALBEDO)}
        mesh.set_bsdf(mi.load_dict({"type": "diffuse", "reflectance": reflectance}))
        self.scene = mi.load_dict(content, parallel=False, optimize=False)
        self.agents_shape = next(s for s in self.scene.shapes() if s.id() == AGENTS_ID)
        self.params = mi.traverse(self.scene)
        self._key = f"{AGENTS_ID}.vertex_positions"
        px = self.agent_pixels()
        #: one-line warnings about the crowd as configured (crowd/animate.py shows them)
        self.warnings = [] if px >= MIN_AGENT_PIXELS else [
            f"crowd: agents are {px:.1f} pixels wide at the region's centre (radius "
            f"{self.radius:.3g}, {n} agents, {config.width}x{config.height}), under "
            f"{MIN_AGENT_PIXELS:g}: raise --res, lower --agents or set -P agent_radius"]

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
                "sampler": {"type": "independent", "sample_count": c.spp},
                "film": {"type": "hdrfilm", "width": c.width, "height": c.height,
                         "rfilter": {"type": "box"}, "pixel_format": "rgb"}}

    def vertices(self, position, heading, lift=None) -> np.ndarray:
        """World vertex positions (N·V, 3) of the agents at these poses."""
        rot, offset = agent_transforms(position, heading, self.radius, self.region, lift)
        v = np.einsum("nij,vj->nvi", rot, self.agent.vertices) + offset[:, None, :]
        return v.reshape(-1, 3)

    def pose(self, position, heading, lift=None) -> None:
        """Moves the agents (one vertex upload, one acceleration-structure update); ``lift``:
        each agent's height above the floor (the walk cycle's bob), default 0."""
        v = self.vertices(position, heading, lift).astype(np.float32)
        self.params[self._key] = mi.Float(v.ravel())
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

    def agent_of(self, prim_index):
        """Agent index of a triangle of the agents' mesh."""
        return prim_index // self.faces_per_agent
