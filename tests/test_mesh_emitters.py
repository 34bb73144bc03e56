"""Mesh area emitters from files (issue 18): OBJ, PLY and Mitsuba ``serialized`` meshes as the
only emitter, rendered by every integrator of :data:`lightcuts.plugins.INTEGRATORS` and
compared with Mitsuba's ``path`` (direct light: ``max_depth = 2``).

``emitter.get_shape()`` hands a plain ``mi.Shape`` back for a mesh, so code that needs mesh
methods (``has_vertex_normals``) broke on such emitters (``light_tree_path`` did). The files
are written here: OBJ as text, PLY by Mitsuba's own writer (``mi.Mesh.write_ply``), and
``serialized`` — which Mitsuba 3 only reads — from the format description in Mitsuba's
``src/shapes/serialized.cpp`` (version 4: zlib-compressed flags, name, counts, float32
positions, optional normals, uint32 faces, then the end-of-file offset dictionary). The four
variants cover the normals Mitsuba emits along: computed vertex normals (OBJ), the same with
``flip_normals`` (OBJ wound the other way), face normals (PLY with ``face_normals``) and a
file's own vertex normals (serialized).

The emitter is a shallow downward pyramid (four faces with different normals), so the light
tree's normal cone is exercised and the smoothly interpolated vertex normals that OBJ and PLY
get (Mitsuba recomputes them) differ from the faces' — both steer where the lamp emits.

Tolerance: every block of 4×4 pixels, each channel, must agree within
``t · σ + bias · reference``; σ is the standard error of the difference measured from K
independent renders of each side (Welch), t the Student critical value Bonferroni-corrected
over the blocks and channels so that noise alone fails a correct integrator with probability
below 1e-3, and ``bias`` is what an integrator may deviate by construction: 0 for the
unbiased ``light_tree_path``; for the point-light-set integrators 4% — their light set
discretises the lamp into ``area_samples`` points (fixed per ``seed``, so no render-to-render
noise shows it) and ``lightcuts``/``ward`` stop at a 2% relative bound per cluster.
"""
from __future__ import annotations

import struct
import zlib

import mitsuba as mi
import numpy as np
import pytest

from lightcuts.plugins import INTEGRATORS
from test_light_tree_path import _t_critical

T = mi.ScalarTransform4f
RES, BLOCK, K = 16, 4, 6
FAMILY_ALPHA = 1e-3  # probability that a correct unbiased integrator fails one comparison
#: Allowed relative deviation by construction of each integrator (see module doc).
BIAS = {"light_tree_path": 0.0, "linear": 0.04, "ward": 0.04, "lightcuts": 0.04,
        "stochastic_lightcuts": 0.04}
#: Camera samples per pixel of each render (K renders each); the reference path tracer's.
SPP = {"light_tree_path": 256, "linear": 16, "ward": 16, "lightcuts": 16,
       "stochastic_lightcuts": 64}
REF_SPP = 1024
#: Area samples of the light-set integrators: ``linear`` and ``ward`` evaluate every light at
#: every sample, so they get fewer: 256 points on a 0.8 × 0.8 lamp one unit away still leave
#: their discretisation far below BIAS (measured on obj, ply, serialized: the worst block at
#: 0.31–0.41 of its tolerance, 1,024 points: 0.28–0.34; image means within 0.3% of path's;
#: an image scaled by 0.9 fails at 1.7–1.9× the tolerance with either), and ward's renders
#: cost a third of their CPU at 1,024 (1.0–3.0 s → 0.5–1.1 s a case).
AREA_SAMPLES = {"linear": 256, "ward": 256}


def pyramid(flip=False):
    """(vertices, faces) of a 0.8 × 0.8 lamp at y = 1.2 with its apex at y = 1.0, every face
    wound so that its normal points down (``flip``: up, for ``flip_normals``)."""
    v = np.array([[-0.4, 1.2, -0.4], [0.4, 1.2, -0.4], [0.4, 1.2, 0.4], [-0.4, 1.2, 0.4],
                  [0.0, 1.0, 0.0]], np.float32)
    faces = []
    for a, b in ((0, 1), (1, 2), (2, 3), (3, 0)):
        f = [a, b, 4]
        n = np.cross(v[f[1]] - v[f[0]], v[f[2]] - v[f[0]])
        if (n[1] > 0) != flip:
            f = [a, 4, b]
        faces.append(f)
    return v, np.array(faces, np.uint32)


def write_obj(path, v, f):
    with open(path, "w") as out:
        out.writelines(f"v {x} {y} {z}\n" for x, y, z in v)
        out.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f)


def write_ply(path, v, f):
    """Through Mitsuba's own PLY writer, with the vertex normals Mitsuba computes."""
    mesh = mi.Mesh("lamp", len(v), len(f), has_vertex_normals=True)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(v.ravel())
    params["faces"] = mi.UInt32(f.ravel())
    params.update()
    mesh.recompute_vertex_normals()
    mesh.write_ply(str(path))


def write_serialized(path, v, f):
    """Version-4 ``serialized`` file of one mesh (see module doc) with explicit vertex normals
    (flag 0x0001; spread outwards, away from the faces' own)."""
    n = v - np.array([0.0, 2.0, 0.0], np.float32)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    flags = 0x1000 | 0x0001  # single precision, vertex normals
    body = struct.pack("<I", flags) + b"lamp\0" + struct.pack("<QQ", len(v), len(f)) \
        + np.ascontiguousarray(v, "<f4").tobytes() + np.ascontiguousarray(n, "<f4").tobytes() \
        + np.ascontiguousarray(f, "<u4").tobytes()
    data = struct.pack("<HH", 0x041C, 0x0004) + zlib.compress(body)
    data += struct.pack("<Q", 0) + struct.pack("<I", 1)  # offset of mesh 0, mesh count
    path.write_bytes(data)


def lamp(kind, tmp_path):
    """The lamp's shape dict, its file written in tmp_path."""
    flip = kind == "obj_flipped"
    v, f = pyramid(flip)
    ext = {"obj": "obj", "obj_flipped": "obj", "ply": "ply", "serialized": "serialized"}[kind]
    path = tmp_path / f"lamp_{kind}.{ext}"
    {"obj": write_obj, "ply": write_ply, "serialized": write_serialized}[ext](path, v, f)
    shape = {"type": ext, "filename": str(path),
             "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [6.0, 5.0, 4.0]}}}
    if flip:
        shape["flip_normals"] = True
    if kind == "ply":
        shape["face_normals"] = True  # drop the file's normals: faceted, no vertex normals
    return shape


def scene_dict(kind, tmp_path, integrator, spp):
    return {
        "type": "scene",
        "integrator": integrator,
        "sensor": {"type": "perspective", "fov": 45,
                   "to_world": T().look_at(origin=[0, 0.5, 2.6], target=[0, 0.3, 0],
                                           up=[0, 1, 0]),
                   "sampler": {"type": "independent", "sample_count": spp},
                   "film": {"type": "hdrfilm", "width": RES, "height": RES,
                            "rfilter": {"type": "box"}}},
        "floor": {"type": "rectangle", "to_world": T().rotate([1, 0, 0], -90).scale(2),
                  "bsdf": {"type": "diffuse",
                           "reflectance": {"type": "rgb", "value": [0.6, 0.6, 0.6]}}},
        "wall": {"type": "rectangle", "to_world": T().translate([0, 1.0, -1.2]).scale([2, 1, 1]),
                 "bsdf": {"type": "diffuse",
                          "reflectance": {"type": "rgb", "value": [0.5, 0.6, 0.7]}}},
        "cube": {"type": "cube", "to_world": T().translate([0.3, 0.2, 0.2]).scale(0.2),
                 "bsdf": {"type": "diffuse",
                          "reflectance": {"type": "rgb", "value": [0.7, 0.4, 0.3]}}},
        "lamp": lamp(kind, tmp_path),
    }


def blocks(scene_of, seeds):
    """(K, blocks·3) block means of the renders with the given seeds, of one loaded scene (its
    light set and tree built once: they depend on the integrator's ``seed``, not the
    render's, so each render is what a freshly loaded scene gives)."""
    import lightcuts

    out = []
    scene = lightcuts.load_dict(scene_of())
    for s in seeds:
        img = np.array(lightcuts.render(scene, seed=s), np.float64)[..., :3]
        assert np.isfinite(img).all()
        b = RES // BLOCK
        out.append(img.reshape(b, BLOCK, b, BLOCK, 3).mean((1, 3)).ravel())
    return np.stack(out)


KINDS = ["obj", "obj_flipped", "ply", "serialized"]


@pytest.fixture(scope="module")
def references(tmp_path_factory):
    cache = {}

    def get(kind):
        if kind not in cache:
            d = tmp_path_factory.mktemp(f"ref_{kind}")
            ref = blocks(lambda: scene_dict(kind, d, {"type": "path", "max_depth": 2},
                                            REF_SPP), range(100, 100 + K))
            mean = ref.mean(0)
            assert mean.max() > 0.05  # lit
            assert mean.std() > 0.1 * mean.mean()  # not constant: falloff, shadow, lamp
            cache[kind] = ref
        return cache[kind]

    return get


@pytest.mark.parametrize("kind", KINDS)
def test_mesh_file_loads_as_mesh_emitter(kind, tmp_path):
    """The file gives a triangle mesh emitter whose shape (as the emitter returns it) is a
    plain mi.Shape that still says it is a mesh — the case that broke the light tree."""
    scene = mi.load_dict(scene_dict(kind, tmp_path, {"type": "path"}, 4))
    (emitter,) = scene.emitters()
    shape = emitter.get_shape()
    assert shape.is_mesh() and shape.class_name() in ("OBJMesh", "PLYMesh", "SerializedMesh")
    assert shape.has_flipped_normals() == (kind == "obj_flipped")
    params = mi.traverse(shape)
    assert len(params["faces"]) == 12 and len(params["vertex_positions"]) == 15
    # face normals only for the PLY (face_normals=true), vertex normals (read or computed) else
    assert (len(params["vertex_normals"]) == 0) == (kind == "ply")
    if kind == "serialized":  # the file's own normals, not recomputed ones
        np.testing.assert_allclose(np.array(params["vertex_normals"])[-3:], [0, -1, 0],
                                   atol=1e-6)
        assert float(np.array(params["vertex_normals"])[0]) < -0.3


@pytest.mark.parametrize("kind", KINDS)
def test_light_tree_cone_contains_emission(kind, tmp_path):
    """The tree's leaf cone of the lamp contains the normals Mitsuba samples it with."""
    from lightcuts.tree.emitter_tree import LightTreeSampler

    scene = mi.load_dict(scene_dict(kind, tmp_path, {"type": "path"}, 4))
    tree = LightTreeSampler(scene)
    shape = scene.emitters()[0].get_shape()
    rng = np.random.default_rng(0)
    u = rng.random((4096, 2)).astype(np.float32)
    ps = shape.sample_position(0.0, mi.Point2f(u[:, 0], u[:, 1]))
    n = np.array(ps.n).T.reshape(-1, 3)
    axis = tree.node_bounds["axis"][tree.root].astype(np.float64)
    cos_o = float(tree.node_bounds["cos_o"][tree.root])
    assert (n @ axis >= cos_o - 1e-6).all()
    assert axis[1] < -0.9  # downwards; obj_flipped: wound upwards, flip_normals turns it


@pytest.mark.parametrize("integrator", INTEGRATORS)
@pytest.mark.parametrize("kind", KINDS)
def test_integrator_matches_path(kind, integrator, tmp_path, references):
    ref = references(kind)
    params = {"type": integrator, "max_depth": 2} if integrator == "light_tree_path" else \
        {"type": integrator, "area_samples": AREA_SAMPLES.get(integrator, 4096)}
    ours = blocks(lambda: scene_dict(kind, tmp_path, params, SPP[integrator]), range(K))
    diff = np.abs(ours.mean(0) - ref.mean(0))
    se = np.sqrt(ours.var(0, ddof=1) / K + ref.var(0, ddof=1) / K)
    crit = _t_critical(FAMILY_ALPHA / (diff.size + 1), 2 * K - 2)
    tol = crit * se + BIAS[integrator] * ref.mean(0) + 1e-6
    worst = int(np.argmax(diff / tol))
    assert (diff <= tol).all(), (integrator, kind, worst, diff[worst], tol[worst],
                                 ref.mean(0)[worst])
    # and the means over the whole image, where noise is small
    assert abs(ours.mean() - ref.mean()) <= BIAS[integrator] * ref.mean() + \
        crit * np.sqrt(ours.mean(1).var(ddof=1) / K + ref.mean(1).var(ddof=1) / K)
