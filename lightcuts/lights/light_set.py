"""Point-light sets: the structure-of-arrays every integrator works on (thesis ch. 3–4.1, §3).

All lights of one *kind* live in one :class:`PointLights` group of Dr.Jit arrays (never one
Mitsuba emitter object per light: Mitsuba's kernels grow with the number of emitters). Groups
are kept apart so that each kind gets its own light tree and a kernel only contains the
geometric term of the kinds a scene really has.

Conventions
- ``position``: the light's position; for DIRECTIONAL lights the unit direction *towards* the
  light (so that directional lights cluster as points on the unit sphere).
- ``axis``: unit emission axis (COSINE, ORIENTED, SPOT); unused otherwise.
- ``intensity``: RGB radiant intensity (W/sr) at the axis; irradiance for DIRECTIONAL lights.
- SPOT lights also carry ``cos_beam`` (full intensity inside) and ``cutoff`` (radians, zero
  outside); the falloff between is linear in the angle, exactly as Mitsuba's ``spot``.
- ``record``: what shading reads per light (position; axis, cos_beam and cutoff where the kind
  has them) once more, in one record of 4 or 8 floats per light, which Dr.Jit reads with one
  packet load per lane (see :mod:`lightcuts.tree.forest`, "Node records"): lightcuts renders
  −3 to −5% CPU time at 256², 100k lights.
"""
from __future__ import annotations

import dataclasses
from enum import IntEnum

import drjit as dr
import mitsuba as mi
import numpy as np

from lightcuts.arrays import floats, uints, vec3


class Kind(IntEnum):
    OMNI = 0
    ORIENTED = 1  # uniform over the front hemisphere
    COSINE = 2  # cosine-weighted: area-light samples and VPLs
    SPOT = 3
    DIRECTIONAL = 4
    VPL = 5  # cosine-weighted, from particle tracing: own tree, attenuation and clamping
    #: VPLs on moving geometry (crowd framework, thesis ch. 2): a tree and an attenuation of
    #: their own, so that the static VPLs' bounds stay tight
    VPL_DYNAMIC = 6

    @property
    def has_axis(self) -> bool:
        return self in (Kind.ORIENTED, Kind.COSINE, Kind.SPOT, Kind.VPL, Kind.VPL_DYNAMIC)

    @property
    def is_vpl(self) -> bool:
        return self in (Kind.VPL, Kind.VPL_DYNAMIC)

    @property
    def is_cosine_weighted(self) -> bool:
        return self in (Kind.COSINE, Kind.VPL, Kind.VPL_DYNAMIC)

    @property
    def label(self) -> str:
        return self.name.lower()


def record_width(kind: Kind) -> int:
    """Floats per light in :attr:`PointLights.record`: a power of two, so that Dr.Jit reads a
    record with packet loads (4: the position; 8: position, axis, cos_beam, cutoff)."""
    return 8 if kind.has_axis else 4


@dataclasses.dataclass
class PointLights:
    """One kind of point light, as Dr.Jit arrays of equal length."""

    kind: Kind
    position: mi.Point3f
    axis: mi.Vector3f
    intensity: mi.Color3f
    emitter: mi.UInt32  # index into LightSet.emitters
    cos_beam: mi.Float | None = None  # SPOT only
    cutoff: mi.Float | None = None  # SPOT only
    #: scene size setting the shadow rays' self-intersection offset (see shading.shadow_ray)
    scene_scale: float = 1.0
    #: what shading reads per light, one record of :attr:`record_width` floats per light
    #: (position, then axis, cos_beam and cutoff where the kind has them): one packet gather
    #: instead of up to eight scalar ones; :meth:`from_numpy`, which every group goes
    #: through, writes it
    record: mi.Float | None = None
    #: SPOT only: the Mitsuba emitters (textured ``spot``, ``projector``) whose intensity
    #: varies per direction, and per light 1 + its index there (0: a plain spot). Such a
    #: light's ``intensity`` bounds its intensity in every direction, and its cone contains
    #: where it emits, so that the tree's bounds hold (:mod:`lightcuts.lights.evaluate`).
    profiles: tuple = ()
    profile: mi.UInt32 | None = None

    @property
    def record_width(self) -> int:
        return record_width(self.kind)

    def __len__(self) -> int:
        return dr.width(self.intensity)

    def numpy(self) -> dict[str, np.ndarray]:
        """Host copies (for tree building and tests)."""
        out = {
            "position": np.array(self.position, dtype=np.float32).reshape(3, -1).T,
            "axis": np.array(self.axis, dtype=np.float32).reshape(3, -1).T,
            "intensity": np.array(self.intensity, dtype=np.float32).reshape(3, -1).T,
            "emitter": np.array(self.emitter, dtype=np.uint32),
        }
        if self.kind == Kind.SPOT:
            out["cos_beam"] = np.array(self.cos_beam, dtype=np.float32)
            out["cutoff"] = np.array(self.cutoff, dtype=np.float32)
        return out

    @classmethod
    def from_numpy(cls, kind: Kind, position, intensity, axis=None, emitter=None,
                   cos_beam=None, cutoff=None, profiles=(), profile=None) -> "PointLights":
        position = np.asarray(position, dtype=np.float32).reshape(-1, 3)
        n = len(position)
        # Constant attributes (a flat emitter's normal) may arrive as a single row.
        axis = np.zeros((n, 3), np.float32) if axis is None else \
            np.broadcast_to(np.asarray(axis, np.float32).reshape(-1, 3), (n, 3))
        emitter = np.zeros(n, np.uint32) if emitter is None else np.asarray(emitter, np.uint32)
        intensity = np.broadcast_to(np.asarray(intensity, np.float32).reshape(-1, 3), (n, 3))
        spot = {}
        rec = np.zeros((n, record_width(kind)), np.float32)
        rec[:, :3] = position
        if kind.has_axis:
            rec[:, 3:6] = axis
        if kind == Kind.SPOT:
            spot = {"cos_beam": floats(cos_beam), "cutoff": floats(cutoff)}
            rec[:, 6] = np.asarray(cos_beam, np.float32).reshape(-1)
            rec[:, 7] = np.asarray(cutoff, np.float32).reshape(-1)
            if profiles:
                spot.update(profiles=tuple(profiles), profile=uints(profile))
        return cls(kind, vec3(mi.Point3f, position), vec3(mi.Vector3f, axis),
                   vec3(mi.Color3f, intensity), uints(emitter), **spot, record=floats(rec))

    @classmethod
    def empty(cls, kind: Kind) -> "PointLights":
        return cls.from_numpy(kind, np.zeros((0, 3)), np.zeros((0, 3)))

    @staticmethod
    def concat(groups: list["PointLights"]) -> "PointLights":
        """Concatenates groups of one kind (host round trip: only done at set-up)."""
        kind = groups[0].kind
        arrays = [g.numpy() for g in groups]
        cat = {k: np.concatenate([a[k] for a in arrays]) for k in arrays[0]}
        profiles, profile = (), []
        for g in groups:  # each group's profile ids, shifted past the earlier groups' profiles
            ids = np.array(g.profile, np.uint32) if g.profiles else np.zeros(len(g), np.uint32)
            profile.append(np.where(ids > 0, ids + len(profiles), 0))
            profiles += g.profiles
        return PointLights.from_numpy(kind, cat["position"], cat["intensity"], cat["axis"],
                                      cat["emitter"], cat.get("cos_beam"), cat.get("cutoff"),
                                      profiles, np.concatenate(profile).astype(np.uint32))




@dataclasses.dataclass
class LightSet:
    """All point lights of a scene, grouped by kind, plus where they came from."""

    groups: dict[Kind, PointLights]
    emitters: list[str]  # a label per source emitter ("AreaLight[3]", ...)
    scene_bbox: tuple[np.ndarray, np.ndarray]

    def __post_init__(self):
        for g in self.groups.values():
            g.scene_scale = max(self.scene_diagonal, 1e-30)

    def offsets(self) -> dict[Kind, int]:
        """Global light index of each group's first light (groups in order)."""
        out, at = {}, 0
        for kind, group in self.groups.items():
            out[kind] = at
            at += len(group)
        return out

    def counts(self) -> dict[str, int]:
        return {k.label: len(g) for k, g in self.groups.items()}

    def __len__(self) -> int:
        return sum(len(g) for g in self.groups.values())

    @property
    def scene_diagonal(self) -> float:
        lo, hi = self.scene_bbox
        return float(np.linalg.norm(hi - lo))
