"""Temporally stable VPLs on moving agents (thesis ch. 2 "VPL generation for animation",
thesis 2.2.2, 4.2.1).

Each face group of an agent model carries a fixed set of *candidate* VPL positions, points of
its triangles (:class:`Candidates`). Every frame, direct light that reaches the agents is
represented by VPLs at those candidates, posed by the agents' mesh itself
(:class:`CrowdCandidates`), so that they move with their agent (rigidly, or with its walk
cycle) instead of jumping from frame to frame:

- each candidate is assigned, once for the whole animation, one point light of the direct light
  set (drawn ∝ luminance of its intensity with a fixed random number per candidate);
- if the candidate's face points towards its light and the light reaches it (the thesis'
  particle "aimed at the candidate"; the engine's shadow rays, which pass through masks and
  null surfaces weighted by their transmission), a VPL is placed at the candidate carrying the
  flux that the candidate's share of the face area receives, divided by the light's
  probability: ``Φ = I·G·cos θ · A_share / p``, reflected as ``Φ·ρ/π`` (diffuse);
- if it is occluded, the light along that ray lands on whatever is hit first: static geometry
  gets its VPLs from ordinary particle tracing and other agents from their own candidates, so
  the particle is dropped rather than deposited at the first hit (the thesis' "else at the
  first hit" would count that flux twice here);
- ordinary light paths whose *first* hit is an agent end there without a VPL (their flux is
  what the candidates represent); their later hits deposit VPLs as usual, on static geometry
  (kind VPL) or on agents (kind VPL_DYNAMIC);
- each candidate VPL continues as a light path of its own (cosine-sampled, with a fixed random
  stream per candidate), so light reflected off agents reaches the rest of the scene.

Face groups: triangles are binned by the dominant axis of their normal (±x, ±y, ±z: six
groups, the six faces of the built-in cube); a group holds ``candidates`` points drawn
area-uniformly over its triangles (stratified, fixed seed). A mesh with thousands of faces thus
gets 6 × ``candidates`` candidates, whatever its face count.
"""
from __future__ import annotations

import dataclasses

import drjit as dr
import mitsuba as mi
import numpy as np

from lightcuts.arrays import floats, uints, vec3
from lightcuts.lights.light_set import Kind, LightSet, PointLights
from lightcuts.lights.evaluate import sample_any
from lightcuts.lights.visibility import MAX_CROSSINGS, ShadowRays
from lightcuts.lights.vpl import generate_vpl_groups, path_streams, trace_paths

from .agents import AgentMesh, Layout

_STREAM_CANDIDATES, _STREAM_LIGHTS, _STREAM_PATHS = 11, 12, 13


@dataclasses.dataclass
class Candidates:
    """Candidate VPL positions of one agent model, in its local frame (footprint radius 1):
    each a point of one triangle, by barycentric coordinates."""

    position: np.ndarray  # (C, 3)
    normal: np.ndarray  # (C, 3) unit, outwards
    area: np.ndarray  # (C,) share of the face group's area (at radius 1)
    triangle: np.ndarray  # (C,) the model's face the candidate lies on
    bary: np.ndarray  # (C, 3) its barycentric coordinates there

    @classmethod
    def on(cls, agent: AgentMesh, per_group: int, seed: int = 0,
           model: int = 0) -> "Candidates":
        v, f = agent.vertices, agent.faces
        a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        cross = np.cross(b - a, c - a)
        area = 0.5 * np.linalg.norm(cross, axis=1)
        face = np.flatnonzero(area > 0)
        a, b, c, cross, area = a[face], b[face], c[face], cross[face], area[face]
        normal = cross / np.linalg.norm(cross, axis=1, keepdims=True)
        axis = np.argmax(np.abs(normal), axis=1)
        group = 2 * axis + (normal[np.arange(len(normal)), axis] > 0)
        # model 0's stream is the one a single-model crowd always had
        stream = [seed, _STREAM_CANDIDATES] + ([model] if model else [])
        rng = np.random.default_rng(np.random.SeedSequence(stream))
        pos, nrm, share, tri, bary = [], [], [], [], []
        for g in np.unique(group):
            idx = np.flatnonzero(group == g)
            cdf = np.cumsum(area[idx]) / area[idx].sum()
            u = (np.arange(per_group) + rng.random(per_group)) / per_group
            t = idx[np.minimum(np.searchsorted(cdf, u, side="right"), len(idx) - 1)]
            r1, r2 = np.sqrt(rng.random(per_group)), rng.random(per_group)
            w = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], axis=1)
            pos.append(w[:, :1] * a[t] + w[:, 1:2] * b[t] + w[:, 2:] * c[t])
            nrm.append(normal[t])
            share.append(np.full(per_group, area[idx].sum() / per_group))
            tri.append(face[t])
            bary.append(w)
        return cls(*(np.concatenate(x) for x in (pos, nrm, share, tri, bary)))

    def __len__(self) -> int:
        return len(self.area)


class CrowdCandidates:
    """Every agent's candidates as points of the agents' mesh (triangle corners and
    barycentric coordinates), so that they are posed by the mesh's own vertices: they move
    with their agent, a walk cycle's deformation included."""

    def __init__(self, layout: Layout, per_group: int, seed: int):
        corners, bary, ratio = [], [], []
        for k, m, idx in layout.groups():
            c = Candidates.on(m, per_group, seed, k)
            tri = m.faces[c.triangle]
            v = m.vertices
            local = 0.5 * np.linalg.norm(np.cross(v[tri[:, 1]] - v[tri[:, 0]],
                                                  v[tri[:, 2]] - v[tri[:, 0]]), axis=1)
            corners.append((layout.vertex_start[idx][:, None, None] + tri[None]).reshape(-1, 3))
            bary.append(np.tile(c.bary, (len(idx), 1)))
            # a candidate's area share scales with its triangle's
            ratio.append(np.tile(c.area / local, len(idx)))
        self.corners, self.bary, self.ratio = (np.concatenate(x) for x in (corners, bary, ratio))

    def __len__(self) -> int:
        return len(self.ratio)

    def world(self, vertices: np.ndarray):
        """Positions, unit normals (M, 3) and areas (M,) on the agents' mesh posed with
        ``vertices`` (crowd.scene.CrowdScene.posed)."""
        v = vertices[self.corners]
        p = np.einsum("mk,mkj->mj", self.bary, v)
        cross = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        norm = np.linalg.norm(cross, axis=1)
        return p, cross / norm[:, None], self.ratio * 0.5 * norm


def _light_choice(lights: LightSet, count: int, seed: int):
    """A light per candidate (global light index) ∝ luminance, and its probability; fixed for
    the animation (the same seed gives the same choice every frame)."""
    y = np.concatenate([np.array(mi.luminance(g.intensity), np.float64)
                        for g in lights.groups.values()])
    y = np.maximum(y, 0.0)
    if not y.sum() > 0:
        raise ValueError("crowd: the direct light set emits nothing; no VPLs can be placed")
    cdf = np.cumsum(y) / y.sum()
    rng = np.random.default_rng(np.random.SeedSequence([seed, _STREAM_LIGHTS]))
    idx = np.minimum(np.searchsorted(cdf, rng.random(count), side="right"), len(y) - 1)
    return idx.astype(np.uint32), y[idx] / y.sum()


def candidate_vpls(scene, agents_shape, direct: LightSet, cand_p, cand_n, cand_area,
                   seed: int, max_depth: int, radius: float):
    """VPLs of the candidates (see module doc) and of their continued light paths:
    ``{Kind.VPL: ..., Kind.VPL_DYNAMIC: ...}``."""
    n = len(cand_area)
    index, prob = _light_choice(direct, n, seed)
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.p = vec3(mi.Point3f, cand_p)
    normal = vec3(mi.Normal3f, cand_n)
    si.n = normal
    si.sh_frame = mi.Frame3f(normal)
    active = dr.full(mi.Bool, True, n)
    s = sample_any(direct, uints(index), si, active)
    cos_face = dr.dot(mi.Vector3f(normal), s.wo)
    flux = s.intensity * s.g * dr.maximum(cos_face, 0.0) * \
        floats(cand_area / prob)
    lit = (cos_face > 0) & dr.any(flux > 0)
    # the engine's shadow rays: through masks and null surfaces, as the cut's own rays go
    flux = ShadowRays.apply(flux, ShadowRays(scene, MAX_CROSSINGS)(s.ray, lit))
    lit &= dr.any(flux > 0)
    # The agents' albedo at the candidate, through their own BSDF (textures included).
    eps = 1e-3 * radius
    probe = mi.Ray3f(si.p + mi.Vector3f(normal) * eps, -mi.Vector3f(normal), 2 * eps)
    hit = scene.ray_intersect(probe, lit)
    ctx = mi.BSDFContext(mi.TransportMode.Importance, mi.BSDFFlags.DiffuseReflection)
    on_agent = lit & hit.is_valid() & (hit.shape == mi.ShapePtr(agents_shape))
    hit.wi = mi.Vector3f(0, 0, 1)
    albedo = hit.bsdf().eval(ctx, hit, mi.Vector3f(0, 0, 1), on_agent) * dr.pi
    albedo = dr.select(on_agent, albedo, 0.0)
    # Reflected radiant intensity of a cosine-weighted VPL: I = Φ·ρ/π.
    inten = flux * albedo / dr.pi
    keep = dr.compress(on_agent & dr.any(inten > 0))
    host = lambda x: np.array(dr.gather(type(x), x, keep), np.float32).reshape(3, -1).T
    out = {Kind.VPL_DYNAMIC: [PointLights.from_numpy(Kind.VPL_DYNAMIC, host(si.p), host(inten),
                                                     host(mi.Vector3f(normal)))],
           Kind.VPL: []}
    if max_depth > 1 and dr.width(keep):
        # Continue each VPL's light path from the candidate: cosine-sampled, weight ρ.
        m = dr.width(keep)
        rng = np.random.default_rng(np.random.SeedSequence([seed, _STREAM_PATHS]))
        # each candidate's own stream (by its index, not its rank among the lit ones), so that
        # a candidate going dark does not shift every later candidate's path
        every = path_streams(n, rng)
        sampler = mi.PCG32(m)
        sampler.state = dr.gather(mi.UInt64, every.state, keep)
        sampler.inc = dr.gather(mi.UInt64, every.inc, keep)
        frame = mi.Frame3f(dr.gather(mi.Vector3f, mi.Vector3f(normal), keep))
        d = frame.to_world(mi.warp.square_to_cosine_hemisphere(
            mi.Point2f(sampler.next_float32(), sampler.next_float32())))
        o = dr.gather(mi.Point3f, si.p, keep)
        ray = mi.Ray3f(o + frame.n * eps, d)
        phi = dr.gather(mi.Color3f, flux * albedo, keep)
        more = trace_paths(scene, ray, phi, sampler, max_depth - 1, (agents_shape,),
                           bounces_before=1)
        for kind in out:
            out[kind].append(more[kind])
    return {k: _concat(k, v) for k, v in out.items()}


def _concat(kind, groups):
    groups = [g for g in groups if len(g)]
    if not groups:
        return PointLights.empty(kind)
    return groups[0] if len(groups) == 1 else PointLights.concat(groups)


def frame_vpls(scene, agents_shape, direct: LightSet, candidates: CrowdCandidates | None,
               vertices, radius, n_paths: int, max_depth: int, seed: int):
    """The frame's VPLs ``{Kind.VPL: static, Kind.VPL_DYNAMIC: on agents}``.

    With ``candidates`` (stable scheme, module doc) the light paths use ``seed`` every frame;
    without, ordinary particle tracing: pass a per-frame ``seed`` for per-frame random VPLs.
    ``vertices``: the agents' mesh as posed (crowd.scene.CrowdScene.posed)."""
    dyn = (agents_shape,)
    if candidates is None:
        return generate_vpl_groups(scene, n_paths, max_depth, seed, dyn) if n_paths else \
            {kind: PointLights.empty(kind) for kind in (Kind.VPL, Kind.VPL_DYNAMIC)}
    cand = candidates.world(vertices)
    out = candidate_vpls(scene, agents_shape, direct, *cand, seed, max_depth, radius)
    if n_paths:
        paths = generate_vpl_groups(scene, n_paths, max_depth, seed, dyn,
                                    skip_dynamic_first_hit=True)
        out = {k: _concat(k, [paths[k], out[k]]) for k in out}
    return out
