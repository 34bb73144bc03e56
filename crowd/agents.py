"""The crowd's agents: meshes, mixed in one crowd and played as walk cycles (thesis ch. 2).

An agent model is one OBJ/PLY mesh, or a walk cycle of meshes of one topology (a folder of
them in name order, or a printf pattern such as ``walk_%02d.obj`` counted from 0 or 1),
normalised in its local frame: footprint centred on the up axis, standing on y = 0, footprint
radius 1 — with frame 0's transform for every mesh of a cycle, so that the cycle does not
wobble. ``agent_mesh`` lists models separated by commas; each agent gets one, drawn with the
seed. All agents are one Mitsuba mesh (crowd.scene): :class:`Layout` says where each agent's
vertices and triangles lie in it and poses them, a cycle's agent showing the mesh of its
walk-cycle phase (:func:`cycle_index`: the phase the bob uses, so the cycle runs at the
agent's own speed).
"""
from __future__ import annotations

import dataclasses
import glob
import os

import mitsuba as mi
import numpy as np

from lightcuts.scene import load_dict

from .motion import BASES

_STREAM_MODEL = 22
MESH_EXTENSIONS = (".obj", ".ply")


@dataclasses.dataclass
class AgentMesh:
    """One agent model in its local frame (module doc): ``vertices`` (V, 3) its rest pose
    (a cycle's first mesh), ``cycle`` (K, V, 3) the cycle's meshes or None (rigid)."""

    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int64
    cycle: np.ndarray | None = None

    @property
    def frames(self) -> np.ndarray:
        """(K, V, 3): the cycle's meshes, or the rigid mesh as a cycle of one."""
        return self.vertices[None] if self.cycle is None else self.cycle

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
        """One OBJ or PLY file through Mitsuba's own loaders, its ``up`` axis ("y" or "z", as
        the file stores it) turned to the agent's up, normalised (see module doc)."""
        return cls(*_read(path, up)).normalised(path)

    @classmethod
    def load_model(cls, spec: str, up: str = "y") -> "AgentMesh":
        """One model of ``agent_mesh`` (module doc): a file, a folder or a printf pattern."""
        files = model_files(spec)
        if len(files) == 1:
            return cls.load(files[0], up)
        meshes = [_read(path, up) for path in files]
        v0, f0 = meshes[0]
        for path, (v, f) in zip(files[1:], meshes[1:]):
            if v.shape != v0.shape or not np.array_equal(f, f0):
                raise ValueError(f"crowd: agent mesh {path}: a walk cycle's meshes must share "
                                 f"one topology ({len(v0)} vertices, {len(f0)} triangles as "
                                 f"{files[0]}); it has {len(v)} vertices, {len(f)} triangles")
        return cls(v0, f0, np.stack([v for v, _ in meshes])).normalised(spec)

    def normalised(self, name: str = "agent mesh") -> "AgentMesh":
        v, f = self.vertices, self.faces
        if len(f) == 0 or len(v) == 0:
            raise ValueError(f"crowd: {name} has no faces")
        frames = self.frames
        if not np.all(np.isfinite(frames)):
            raise ValueError(f"crowd: {name} has non-finite vertex positions")
        area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]),
                                    axis=1)
        if not area.sum() > 0:
            raise ValueError(f"crowd: {name} has no faces of non-zero area")
        centre = 0.5 * (v.min(0) + v.max(0))
        shift = np.array([centre[0], v[:, 1].min(), centre[2]])
        radius = np.sqrt((v[:, 0] - shift[0]) ** 2 + (v[:, 2] - shift[2]) ** 2).max()
        if not radius > 0:
            raise ValueError(f"crowd: {name} has no horizontal extent")
        out = (frames - shift) / radius
        return AgentMesh(out[0], f, None if self.cycle is None else out)

    def scaled(self, s: float) -> "AgentMesh":
        return AgentMesh(self.vertices * s, self.faces,
                         None if self.cycle is None else self.cycle * s)

    @property
    def height(self) -> float:
        """The tallest the model stands over its cycle (local units)."""
        return float(self.frames[..., 1].max())


def model_files(spec: str) -> list[str]:
    """The mesh files of one model (module doc); FileNotFoundError / ValueError naming it."""
    if os.path.isdir(spec):
        files = sorted(p for p in glob.glob(os.path.join(spec, "*"))
                       if os.path.splitext(p)[1].lower() in MESH_EXTENSIONS)
        if not files:
            raise ValueError(f"crowd: agent mesh folder {spec} holds no .obj or .ply file")
        return files
    if "%" in spec:
        try:
            first = 0 if os.path.isfile(spec % 0) else 1
            files = []
            while os.path.isfile(spec % (first + len(files))):
                files.append(spec % (first + len(files)))
        except (TypeError, ValueError):
            raise ValueError(f"crowd: agent mesh pattern {spec!r} is not a printf pattern of "
                             "one integer (e.g. walk_%02d.obj)") from None
        if not files:
            raise FileNotFoundError(f"crowd: agent_mesh not found: {spec} (no {spec % 0} or "
                                    f"{spec % 1})")
        return files
    if not os.path.isfile(spec):
        raise FileNotFoundError(f"crowd: agent_mesh not found: {spec}")
    return [spec]


def specs(agent_mesh: str) -> list[str]:
    """The models of an ``agent_mesh`` value, each checked to name mesh files."""
    out = [s.strip() for s in agent_mesh.split(",")]
    if not all(out):
        raise ValueError(f"crowd: agent_mesh = {agent_mesh!r} has an empty entry; allowed: "
                         "files, folders or patterns separated by commas")
    for spec in out:
        model_files(spec)
    return out


def _read(path: str, up: str):
    ext = os.path.splitext(path)[1].lower()
    if ext not in MESH_EXTENSIONS:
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
    return v @ BASES[up], f


def choose_models(agents: int, models: int, seed: int) -> np.ndarray:
    """Each agent's model index, drawn with the seed (all 0 with one model)."""
    if models == 1:
        return np.zeros(agents, np.int64)
    rng = np.random.default_rng(np.random.SeedSequence([seed, _STREAM_MODEL]))
    return rng.integers(0, models, agents)


def cycle_index(phase: np.ndarray, frames: int) -> np.ndarray:
    """The mesh of a ``frames``-mesh cycle shown at walk-cycle ``phase`` (in cycles)."""
    return np.floor(np.asarray(phase) * frames).astype(np.int64) % frames


class Layout:
    """Where each agent of a crowd lies in the one mesh of all agents (module doc)."""

    def __init__(self, models: list[AgentMesh], model: np.ndarray):
        self.models, self.model = models, np.asarray(model, np.int64)
        nv = np.array([len(m.vertices) for m in models])[self.model]
        nf = np.array([len(m.faces) for m in models])[self.model]
        self.vertex_start = np.concatenate([[0], np.cumsum(nv)])
        self.face_start = np.concatenate([[0], np.cumsum(nf)])
        self.faces = np.empty((self.face_start[-1], 3), np.int64)
        for k, m, idx in self.groups():
            rows = self.face_start[idx][:, None] + np.arange(len(m.faces))
            self.faces[rows] = m.faces[None] + self.vertex_start[idx][:, None, None]

    def groups(self):
        """(model index, model, its agents' indices) for every model some agent uses."""
        for k, m in enumerate(self.models):
            idx = np.flatnonzero(self.model == k)
            if len(idx):
                yield k, m, idx

    @property
    def vertex_count(self) -> int:
        return int(self.vertex_start[-1])

    def vertices(self, rot, offset, phase=None) -> np.ndarray:
        """World vertices (all agents', (V_total, 3)) for per-agent (N, 3, 3) ``rot`` and
        (N, 3) ``offset``; ``phase``: the walk-cycle phase (N,) that picks a cycle's mesh."""
        out = np.empty((self.vertex_count, 3))
        for k, m, idx in self.groups():
            if m.cycle is None:
                v = np.einsum("nij,vj->nvi", rot[idx], m.vertices)
            else:
                local = m.cycle[cycle_index(np.zeros(len(idx)) if phase is None else
                                            np.asarray(phase)[idx], len(m.cycle))]
                v = np.einsum("nij,nvj->nvi", rot[idx], local)
            rows = self.vertex_start[idx][:, None] + np.arange(len(m.vertices))
            out[rows] = v + offset[idx][:, None, :]
        return out

    def agent_of(self, prim_index) -> np.ndarray:
        """Agent index of triangles of the agents' mesh."""
        return np.searchsorted(self.face_start, np.asarray(prim_index, np.int64),
                               side="right") - 1
