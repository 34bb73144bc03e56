"""The crowd framework's per-frame stages: scene and agents, candidate VPLs, threshold map,
the frame pipeline (crowd/)."""
import dataclasses

import mitsuba as mi
import numpy as np
import pytest

from crowd.config import CrowdConfig
from crowd.frame import FrameRenderer, indirect_integrator, pixel_seed
from crowd.scene import AgentMesh, CrowdScene
from crowd.stable_vpl import Candidates, CrowdCandidates, candidate_vpls
from crowd.threshold import feeler_directions, reduce_feelers
from lightcuts.lights.emitters import light_set_from_scene
from lightcuts.lights.light_set import Kind
from lightcuts.lights.vpl import generate_vpl_groups
from scenes import assert_nontrivial

TINY = CrowdConfig(agents=12, width=32, height=32, frames=3, vpls=500, area_samples=256,
                   mlaa=False)


def flux(lights):
    return float(np.array(mi.luminance(lights.intensity)).sum())


# -- agents and geometry -------------------------------------------------------------------
def test_cube_agent_is_closed_and_outward():
    a = AgentMesh.cube()
    v, f = a.vertices, a.faces
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    centre = v.mean(0)
    assert np.all(np.einsum("ij,ij->i", n, v[f].mean(1) - centre) > 0)
    assert np.isclose(np.sqrt(v[:, 0] ** 2 + v[:, 2] ** 2).max(), 1.0)
    assert np.isclose(v[:, 1].min(), 0.0)


def test_posed_agents_are_hit_where_they_stand():
    crowd = CrowdScene(TINY)
    pos = np.array([[-0.5 + 0.1 * i, 0.3 * (i % 3) - 0.3] for i in range(12)])
    heading = np.linspace(0, 3, 12)
    lift = np.linspace(0, 0.02, 12)  # the walk cycle's bob
    crowd.pose(pos, heading, lift)
    # A ray straight down onto each agent's centre hits that agent's top.
    o = mi.Point3f(mi.Float(pos[:, 0]), mi.Float(np.full(12, 0.5)), mi.Float(pos[:, 1]))
    si = crowd.scene.ray_intersect(mi.Ray3f(o, mi.Vector3f(0, -1, 0)))
    assert np.all(np.array(si.shape == mi.ShapePtr(crowd.agents_shape)))
    assert np.array_equal(np.array(crowd.agent_of(si.prim_index)), np.arange(12))
    top = crowd.region.y + 1.6 * crowd.radius + lift
    assert np.allclose(np.array(si.p.y), top, atol=1e-5)
    # each agent's albedo, from the palette, as Mitsuba's BSDF evaluates it where it is hit
    rho = np.array(si.bsdf().eval_diffuse_reflectance(si)).T
    assert np.allclose(rho, crowd.albedo, atol=1e-6) and len(np.unique(rho, axis=0)) > 2


def test_agent_mesh_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="agent_mesh not found"):
        CrowdConfig(agent_mesh=str(tmp_path / "none.obj")).validate()
    empty = tmp_path / "empty.obj"
    empty.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    with pytest.raises(ValueError, match="empty.obj"):
        AgentMesh.load(str(empty))
    flat = AgentMesh(np.zeros((3, 3)), np.array([[0, 1, 2]]))
    with pytest.raises(ValueError, match="non-zero area"):
        flat.normalised()


def test_user_mesh_agent(tmp_path):
    # A tetrahedron written as OBJ: loaded through Mitsuba, normalised, posed.
    path = tmp_path / "tet.obj"
    path.write_text("v 0 0 0\nv 2 0 0\nv 0 0 2\nv 0 3 0\nf 1 3 2\nf 1 2 4\nf 2 3 4\nf 3 1 4\n")
    config = dataclasses.replace(TINY, agent_mesh=str(path))
    crowd = CrowdScene(config)
    assert len(crowd.layout.faces) == 12 * 4
    v = crowd.agent.vertices
    assert np.isclose(np.sqrt(v[:, 0] ** 2 + v[:, 2] ** 2).max(), 1.0)
    # stored z-up (3 high along z over a 2 × 2 footprint): --agent-up z stands it up
    assert np.isclose(v[:, 1].max(), 3 / np.sqrt(2))
    z_up = tmp_path / "tet_z.obj"
    z_up.write_text("v 0 0 0\nv 2 0 0\nv 0 -2 0\nv 0 0 3\nf 1 3 2\nf 1 2 4\nf 2 3 4\nf 3 1 4\n")
    standing = AgentMesh.load(str(z_up), up="z").vertices
    assert np.isclose(standing[:, 1].max(), 3 / np.sqrt(2)) and np.isclose(standing[:, 1].min(), 0)
    assert np.allclose(np.sort(standing, 0), np.sort(v, 0))


def write_prism(path, sides: int, height: float):
    """An OBJ of a regular prism: ring radius 1, flat top at ``height``."""
    a = 2 * np.pi * np.arange(sides) / sides
    ring = np.stack([np.cos(a), np.zeros(sides), np.sin(a)], 1)
    v = np.vstack([ring, ring + [0, height, 0]])
    f = [(i, (i + 1) % sides, sides + i) for i in range(sides)] + \
        [((i + 1) % sides, sides + (i + 1) % sides, sides + i) for i in range(sides)] + \
        [(0, i + 1, i) for i in range(1, sides - 1)] + \
        [(sides, sides + i, sides + i + 1) for i in range(1, sides - 1)]
    path.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in v) +
                    "".join(f"f {i + 1} {j + 1} {k + 1}\n" for i, j, k in f))
    return str(path)


def tops(crowd, pos):
    """The height of each agent's top, by a ray down onto its centre, and whose it is."""
    o = mi.Point3f(mi.Float(pos[:, 0]), mi.Float(np.full(len(pos), 0.9)), mi.Float(pos[:, 1]))
    si = crowd.scene.ray_intersect(mi.Ray3f(o, mi.Vector3f(0, -1, 0)))
    assert np.all(np.array(si.shape == mi.ShapePtr(crowd.agents_shape)))
    return np.array(si.p.y) - crowd.region.y, crowd.agent_of(si.prim_index)


def test_mixed_animated_agents_of_a_given_height(tmp_path):
    """Two models, a hexagonal prism (20 triangles) and a 4-mesh walk cycle of square prisms
    1.0-1.6 radii tall (12 triangles): each agent is one of them as the seed drew (both used;
    another seed draws another split), a ray down onto each agent meets its own model's top
    — the cycle's mesh chosen by the phase — and ``agent_height`` makes every model that
    tall (a cycle at its tallest)."""
    hexagon = write_prism(tmp_path / "hex.obj", 6, 2.0)
    (tmp_path / "walk").mkdir()
    for k in range(4):
        write_prism(tmp_path / "walk" / f"sq_{k:02d}.obj", 4, 1.0 + 0.2 * k)
    config = dataclasses.replace(TINY, agent_mesh=f"{hexagon},{tmp_path / 'walk'}")
    crowd = CrowdScene(config)
    model = crowd.layout.model
    assert set(model) == {0, 1}
    other = CrowdScene(dataclasses.replace(config, seed=1)).layout.model
    assert not np.array_equal(other, model) and set(other) == {0, 1}
    assert len(crowd.layout.faces) == np.where(model == 0, 20, 12).sum()
    pos = np.array([[-0.55 + 0.1 * i, 0.3 * (i % 3) - 0.3] for i in range(12)])
    phase = np.arange(12) * 0.25 + 0.1  # cycle meshes 0, 1, 2, 3, 0, ...
    crowd.pose(pos, np.zeros(12), None, phase)
    top, whose = tops(crowd, pos)
    assert np.array_equal(whose, np.arange(12))
    # the square prism's footprint radius is its ring's: 1.0 + 0.2 k radii tall
    want = np.where(model == 0, 2.0, 1.0 + 0.2 * (np.arange(12) % 4)) * crowd.radius
    assert np.allclose(top, want, atol=1e-5)
    tall = CrowdScene(dataclasses.replace(config, agent_height=0.3))
    tall.pose(pos, np.zeros(12), None, np.full(12, 0.8))  # the cycle's tallest mesh
    top, _ = tops(tall, pos)
    assert np.allclose(top, 0.3, atol=1e-5)
    assert tall.radius == pytest.approx(0.3 / 1.6)  # the square prisms are the widest
    with pytest.raises(ValueError, match="agent_height"):
        dataclasses.replace(config, agent_height=0.3, agent_radius=0.1).validate()
    with pytest.raises(FileNotFoundError, match="agent_mesh"):
        dataclasses.replace(config, agent_mesh=f"{hexagon},{tmp_path}/none_%02d.obj").validate()


@pytest.mark.parametrize("change, match", [
    ({"t_min": 0.1, "t_max": 0.05}, "t_min"), ({"separation": -1.0}, "separation"),
    ({"random_weight": 1.5}, "random_weight"), ({"region": "nowhere"}, "region"),
    ({"agents": 2000, "agent_radius": 0.1}, "room"), ({"w_motion": -1.0}, "w_motion")])
def test_bad_input_is_refused_before_any_frame(change, match):
    with pytest.raises(ValueError, match=match):
        FrameRenderer(dataclasses.replace(TINY, **change))


# -- candidate VPLs ------------------------------------------------------------------------
def test_candidates_lie_on_the_agent_and_share_its_area():
    agent = AgentMesh.cube()
    c = Candidates.on(agent, 5, seed=3)
    assert len(c) == 6 * 5
    v, f = agent.vertices, agent.faces
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]),
                                axis=1).sum()
    assert np.isclose(c.area.sum(), area)
    # On the box's surface: some coordinate at its extreme, normal along that axis.
    lo, hi = v.min(0), v.max(0)
    on_face = np.isclose(c.position, lo) | np.isclose(c.position, hi)
    assert np.all(on_face.any(1))
    assert np.allclose(np.abs(c.normal).max(1), 1.0)
    assert np.array_equal(Candidates.on(agent, 5, seed=3).position, c.position)


def test_candidate_flux_matches_particle_tracing():
    """Direct light arriving on the agents, reflected (one bounce): the candidates' VPLs carry
    the same total power as ordinary particle tracing's first-hit VPLs on the agents (an
    independent estimator: Mitsuba's emitter.sample_ray)."""
    config = dataclasses.replace(TINY, agents=30)
    r = FrameRenderer(config)
    r.crowd.pose(*r.pose(0))
    direct = light_set_from_scene(r.scene, 4096, 4096, 0)
    cand = CrowdCandidates(r.crowd.layout, 16, 0).world(r.crowd.posed)
    ours = candidate_vpls(r.scene, r.crowd.agents_shape, direct, *cand, seed=0, max_depth=1,
                          radius=r.crowd.radius)
    ref = generate_vpl_groups(r.scene, 400_000, 1, 7, (r.crowd.agents_shape,))
    assert len(ours[Kind.VPL]) == 0
    assert flux(ours[Kind.VPL_DYNAMIC]) == pytest.approx(flux(ref[Kind.VPL_DYNAMIC]), rel=0.05)
    # Skipping the agents' first hits removes exactly that part of ordinary tracing.
    skip = generate_vpl_groups(r.scene, 400_000, 1, 7, (r.crowd.agents_shape,),
                               skip_dynamic_first_hit=True)
    assert len(skip[Kind.VPL_DYNAMIC]) == 0
    assert flux(skip[Kind.VPL]) == pytest.approx(flux(ref[Kind.VPL]), rel=1e-6)


def test_candidate_light_passes_through_a_mask():
    """A mask of opacity 0.4 spanning the room under the ceiling light: every candidate's
    shadow ray crosses it once, so each candidate VPL keeps exactly 1 − 0.4 of its intensity
    (the engine's ShadowRays; a plain ray_test would drop them all)."""
    crowd = CrowdScene(dataclasses.replace(TINY, palette=False))
    pose = np.array([[-0.5 + 0.1 * i, 0.3 * (i % 3) - 0.3] for i in range(12)]), \
        np.linspace(0, 3, 12), None
    crowd.pose(*pose)
    cand = CrowdCandidates(crowd.layout, 4, 0).world(crowd.posed)
    content = {"type": "scene", **{f"s{i}": s for i, s in enumerate(crowd.scene.shapes())},
               "mask": {"type": "rectangle", "to_world": mi.ScalarTransform4f().translate(
                   [0, 0.9, 0]).rotate([1, 0, 0], 90),
                   "bsdf": {"type": "mask", "opacity": 0.4, "bsdf": {"type": "diffuse"}}}}
    masked = mi.load_dict(content)
    direct = light_set_from_scene(crowd.scene, 256, 256, 0)
    agents = next(s for s in masked.shapes() if s.id() == crowd.agents_shape.id())
    open_, through = (candidate_vpls(scene, shape, direct, *cand, seed=0, max_depth=1,
                                     radius=crowd.radius)[Kind.VPL_DYNAMIC]
                      for scene, shape in ((crowd.scene, crowd.agents_shape), (masked, agents)))
    a, b = np.array(open_.intensity), np.array(through.intensity)
    assert_nontrivial(a)
    assert a.shape == b.shape and np.allclose(b, 0.6 * a, rtol=1e-5)
    # Candidates turned away from the light go dark; every other candidate's continued light
    # path keeps its own random stream, so its VPLs on static geometry stay where they were.
    p, n, area = cand
    dark = n.copy()
    dark[::3] *= -1
    paths = [candidate_vpls(crowd.scene, crowd.agents_shape, direct, p, normal, area, seed=0,
                            max_depth=2, radius=crowd.radius)[Kind.VPL].numpy()["position"]
             for normal in (n, dark)]
    assert 0 < len(paths[1]) < len(paths[0])
    assert np.linalg.norm(paths[1][:, None] - paths[0][None], axis=2).min(1).max() < 1e-6


def test_stable_vpls_move_rigidly_with_their_agents():
    r = FrameRenderer(dataclasses.replace(TINY, vpls=0, vpl_max_depth=1))
    local = []
    for frame in (0, 1):
        r.crowd.pose(*r.pose(frame))
        v = r.vpls(frame)[Kind.VPL_DYNAMIC].numpy()
        cand, _, _ = r.candidates.world(r.crowd.posed)
        # Every VPL sits exactly on a candidate of this frame.
        d = np.linalg.norm(v["position"][:, None] - cand[None], axis=2).min(1)
        assert d.max() < 1e-5
        local.append(len(v["position"]))
    assert local[0] > 0


# -- threshold map -------------------------------------------------------------------------
def brute_force_map(agents, dist, own, velocity, max_speed, d_max, wd, wm, t_min, t_max):
    out = []
    for a_row, d_row, o in zip(agents, dist, own):
        nearest = {}
        for a, d in zip(a_row, d_row):
            if a >= 0 and (a not in nearest or d < nearest[a]):
                nearest[a] = d
        w = {a: 1 - min(d, d_max) / d_max for a, d in nearest.items()}
        depth = sum(w.values()) / len(a_row)
        v0 = velocity[o] if o >= 0 else np.zeros(2)
        ws = sum(w.values())
        motion = sum(w[a] * np.linalg.norm(velocity[a] - v0) for a in w) / ws / (2 * max_speed) \
            if ws > 0 else 0.0
        out.append(t_min + (t_max - t_min) * min(max(wd * depth + wm * motion, 0), 1))
    return np.array(out)


def test_feeler_reduction_matches_brute_force():
    rng = np.random.default_rng(5)
    p, k, n = 400, 13, 6
    agents = np.where(rng.random((p, k)) < 0.4, rng.integers(0, n, (p, k)), -1)
    dist = np.where(agents >= 0, rng.random((p, k)) * 0.6, np.inf)
    own = np.where(rng.random(p) < 0.3, rng.integers(0, n, p), -1)
    vel = rng.normal(size=(n, 2)) * 0.2
    args = (vel, 0.35, 0.5, 1.3, 0.8, 0.01, 0.06)
    got = reduce_feelers(agents, dist, own, *args, np.ones(p, bool), (20, 20))
    want = brute_force_map(agents, dist, own, *args)
    assert np.allclose(got.threshold.ravel(), want, atol=1e-6)
    assert got.threshold.min() >= 0.01 and got.threshold.max() <= 0.06


def test_feeler_directions_cover_the_hemisphere():
    d = feeler_directions(13)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0) and np.all(d[:, 2] > 0)
    # Cosine-weighted: the mean of cos θ is 2/3 for the exact distribution.
    assert d[:, 2].mean() == pytest.approx(2 / 3, abs=0.03)


def test_map_is_coarser_in_the_crowd_and_t_min_elsewhere():
    r = FrameRenderer(dataclasses.replace(TINY, agents=30, width=48, height=48))
    r.crowd.pose(*r.pose(0))
    m = r.threshold_map(0)
    t_min, t_max = TINY.t_min, TINY.t_max
    assert m.threshold.min() == pytest.approx(t_min)
    assert m.threshold.max() > t_min + 0.2 * (t_max - t_min)
    # Pixels with no agent within the feelers' reach keep t_min.
    assert np.all(m.threshold[(m.agents_seen == 0) & (m.threshold < t_max)] == np.float32(t_min))
    # Without the terms' weights the map is t_min wherever a surface is seen.
    r0 = FrameRenderer(dataclasses.replace(TINY, w_depth=0.0, w_motion=0.0))
    r0.crowd.pose(*r0.pose(0))
    m0 = r0.threshold_map(0)
    assert set(np.unique(m0.threshold)) <= {np.float32(t_min), np.float32(t_max)}


# -- the frame -----------------------------------------------------------------------------
def test_frame_is_a_pure_function_of_config_and_frame():
    a = FrameRenderer(TINY)
    f2 = a.render(2)
    f0 = a.render(0)
    b = FrameRenderer(dataclasses.replace(TINY, frames=5))  # nor on the number of frames
    assert_nontrivial(f0.rgb, "frame 0")
    assert np.array_equal(b.render(0).rgb, f0.rgb)
    assert np.array_equal(b.render(2).rgb, f2.rgb)
    assert not np.array_equal(f0.rgb, f2.rgb)
    assert set(f0.layers) == {"direct", "indirect", "threshold", "cut_size", "shadow_rays"}
    assert np.all(np.isfinite(f0.rgb)) and f0.layers["indirect"].mean() > 0
    assert np.allclose(f0.rgb, f0.layers["direct"] + f0.layers["indirect"])
    assert f0.stats["vpls_static"] > 0 and f0.stats["vpls_dynamic"] > 0


USER_SCENE = """<scene version="3.0.0">
    <sensor type="perspective">
        <float name="fov" value="50"/>
        <transform name="to_world"><lookat origin="0, 3, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/></film>
    </sensor>
    <shape type="rectangle" id="ground">
        <transform name="to_world"><rotate x="1" angle="-90"/><scale value="2"/><translate y="0.5"/></transform>
        <bsdf type="diffuse"/>
    </shape>
    <shape type="sphere" id="rock"><point name="center" x="1.5" y="1" z="-1.5"/><float name="radius" value="0.4"/></shape>
    <emitter type="point"><point name="position" x="0" y="3" z="0"/><rgb name="intensity" value="8"/></emitter>
    <emitter type="constant"><rgb name="radiance" value="0.1"/></emitter>
</scene>"""


def test_user_scene_with_named_region(tmp_path):
    """Any XML scene as the environment: the agents stand on the named shape's top, the camera
    is the scene's (at the crowd's resolution), every emitter kind lights the frame."""
    path = tmp_path / "set.xml"
    path.write_text(USER_SCENE)
    config = dataclasses.replace(TINY, scene=str(path), region="ground", width=40, height=30)
    r = FrameRenderer(config)
    assert (r.crowd.region.x0, r.crowd.region.x1, r.crowd.region.y) == pytest.approx(
        (-2.0, 2.0, 0.5))
    pos = r.trajectory.position
    assert np.all((pos[..., 0] > -2) & (pos[..., 0] < 2) & (pos[..., 1] > -2) & (pos[..., 1] < 2))
    f = r.render(1)
    assert f.rgb.shape == (30, 40, 3) and np.all(np.isfinite(f.rgb))
    assert f.stats["vpls_dynamic"] > 0 and f.layers["indirect"].mean() > 0
    assert set(r.direct_lights.counts()) == {"omni", "directional"}
    # no id "floor": the largest upward-facing surface, the same rectangle
    assert FrameRenderer(dataclasses.replace(config, region=None)).crowd.region == r.crowd.region


def test_scene_without_a_perspective_camera_is_refused(tmp_path):
    path = tmp_path / "ortho.xml"
    path.write_text(USER_SCENE.replace('type="perspective"', 'type="orthographic"')
                    .replace('<float name="fov" value="50"/>', ""))
    with pytest.raises(ValueError, match="perspective"):
        FrameRenderer(dataclasses.replace(TINY, scene=str(path), region="ground"))


def _path(r, max_depth, spp):
    """Mitsuba's path of the crowd as posed, through its camera with an independent sampler."""
    integrator = mi.load_dict({"type": "path", "max_depth": max_depth})
    return np.array(mi.render(r.scene, sensor=r.crowd.reference_sensor(), integrator=integrator,
                              spp=spp, seed=1))[..., :3]


def test_default_frame_matches_path():
    """The default frame's light against Mitsuba's ``path`` (max_depth = the VPL bounces + 2,
    so the same light paths; indirect = depth 6 − depth 2 with one seed, which cancels most of
    the noise), a reference that shares neither the light set nor the attenuation.

    Tolerances, from 4 seeds at this size (32², 12 agents, 4,000 light paths, path 512 spp):
    the exact unclamped sum over the frame's VPLs was within ±2.0% of path (the VPLs and 1/d²
    are right; the thesis' 1/(1 + d²), the old default, gives −53%), so 4% here; the clamp (1%
    of a pixel per VPL) then removes 7–9% of the indirect light and the whole frame came within
    −2.1…−3.8%, hence 12% and 5%. The direct layer came within ±1.3%: 3%."""
    c = CrowdConfig(agents=12, width=32, height=32, frames=1, mlaa=False)  # default lighting
    r = FrameRenderer(c)
    f = r.render(0)
    full, direct = _path(r, c.vpl_max_depth + 2, 512), _path(r, 2, 512)
    indirect = assert_nontrivial(full - direct, "path's indirect light")
    lum = lambda img: float((img @ [0.2126, 0.7152, 0.0722]).mean())
    unclamped = indirect_integrator(dataclasses.replace(c, clamp=0.0), "linear")
    exact, _ = r.render_indirect(r.vpls(0), None, pixel_seed(c.seed), unclamped)
    assert lum(exact) == pytest.approx(lum(indirect), rel=0.04)
    assert lum(f.layers["indirect"]) == pytest.approx(lum(indirect), rel=0.12)
    assert lum(f.layers["direct"]) == pytest.approx(lum(direct), rel=0.03)
    assert lum(f.rgb) == pytest.approx(lum(full), rel=0.05)


def test_direct_grid_follows_path_as_agents_move():
    """The direct pass on its 4×4 grid per pixel (``direct_spp``) against one sample at the
    pixel's centre: e_t = direct layer − Mitsuba's direct light of frame t (path, max_depth 2,
    independent sampler, one seed for both frames), mean |e_1 − e_0| over the pixels no agent
    covers in either frame. Measured at 64² (benchmarks/crowd_pipeline.py): 0.96% → 0.18% of
    the mean within a pixel of the agents, where the error moves with them; here (32², agents
    a few pixels wide) 0.61–0.64% → 0.32–0.37% against references of two seeds at 256 and
    1,024 spp (the references' own part 0.14% and 0.08%), so at most 0.7× is asked. Both
    frames on the grid also keep their mean within 3% of path's."""
    from crowd.threshold import primary_hits

    config = dataclasses.replace(TINY, frames=2, vpls=0, candidates=1, threshold_map=False)
    r = FrameRenderer(config)
    lum = lambda img: img @ [0.2126, 0.7152, 0.0722]
    refs, masks, direct = [], [], {1: [], 16: []}
    for f in range(2):
        r.crowd.pose(*r.pose(f))
        refs.append(lum(assert_nontrivial(_path(r, 2, 256), f"path's direct light, frame {f}")))
        si, shape = primary_hits(r.scene, r.scene.sensors()[0])
        masks.append(np.array(si.is_valid() & (si.shape != mi.ShapePtr(r.crowd.agents_shape)))
                     .reshape(shape))
        for spp in direct:
            direct[spp].append(lum(r._render(r.direct, pixel_seed(config.seed), spp)[0]))
    both = masks[0] & masks[1]
    assert 0 < both.sum() < both.size
    flicker = {spp: np.abs((d[1] - refs[1]) - (d[0] - refs[0]))[both].mean() / refs[1][both].mean()
               for spp, d in direct.items()}
    assert flicker[16] < 0.7 * flicker[1], flicker
    for d, ref in zip(direct[16], refs):
        assert d.mean() == pytest.approx(ref.mean(), rel=0.03)


def test_grid_sizes_and_mlaa():
    """The camera's samples form an n × n grid: other counts are refused in one line; MLAA
    blends only frames whose direct pass takes one sample (its edges unresolved)."""
    for change, what in ((dict(spp=2), "spp = 2"), (dict(direct_spp=8), "= 8"),
                         (dict(direct_spp=4, gather_points=2), "= 8")):
        with pytest.raises(ValueError, match=f"{what} is not a square"):
            dataclasses.replace(TINY, **change).validate()
    dataclasses.replace(TINY, direct_spp=4, gather_points=4).validate()
    r = FrameRenderer(dataclasses.replace(TINY, width=16, height=16, frames=1, vpls=0,
                                          candidates=1, threshold_map=False, mlaa=True))
    for spp in (1, 4):
        r.config = dataclasses.replace(r.config, direct_spp=spp)  # one scene for both
        f = r.render(0)
        plain = f.layers["direct"] + f.layers["indirect"]
        assert_nontrivial(plain, "the frame before MLAA")
        assert np.array_equal(f.rgb, plain) == (spp > 1)


# -- agent size -----------------------------------------------------------------------------
def test_automatic_radius_does_not_collapse_with_the_count():
    """Up to 36 agents the discs cover 12% of the region (as before); beyond, the coverage
    grows to 30%, so 1,000 agents in the default box get radius √(0.3·4/(π·1000)) = 0.0195,
    not 0.0124, and are still placed (30% of discs is under the packing rule)."""
    radius = {n: CrowdConfig(agents=n).radius_for(4.0) for n in (12, 36, 100, 1000)}
    assert radius[12] == pytest.approx(np.sqrt(0.12 * 4 / (np.pi * 12)))
    assert radius[1000] == pytest.approx(np.sqrt(0.3 * 4 / (np.pi * 1000)))
    assert radius[12] > radius[36] > radius[100] > radius[1000]
    from crowd.motion import Region, place_agents
    assert len(place_agents(1000, Region(-1, 1, -1, 1), radius[1000], 0)) == 1000


def test_warning_for_agents_of_a_few_pixels():
    """The projected width that decides the warning, against the pixels one agent covers in a
    row of primary hits (an independent measurement by ray casting), and the warning itself."""
    from crowd.threshold import primary_hits

    config = dataclasses.replace(TINY, agents=1, width=128, height=128, agent_radius=0.1)
    crowd = CrowdScene(config)
    assert crowd.warnings == []
    r = crowd.region
    crowd.pose(np.array([[0.5 * (r.x0 + r.x1), 0.5 * (r.z0 + r.z1)]]), np.zeros(1))
    si, shape = primary_hits(crowd.scene, crowd.scene.sensors()[0])
    covered = np.array(si.shape == mi.ShapePtr(crowd.agents_shape)).reshape(shape)
    # a cube of footprint radius r is √2·r wide face-on, its top recedes: the widest row
    widest = covered.sum(1).max()
    assert widest == pytest.approx(crowd.agent_pixels() / np.sqrt(2), abs=1.5)  # of 7.9
    small = CrowdScene(dataclasses.replace(config, agent_radius=0.01))
    assert len(small.warnings) == 1 and "pixels wide" in small.warnings[0]


# -- camera path ----------------------------------------------------------------------------
def test_camera_follows_its_keyframes():
    """Keyframes at frames 0 and 4 with one target: at frame 2 the camera's rays start at the
    origins' midpoint and the centre pixel's ray passes through the target (Mitsuba's own
    sensor.sample_ray, not our interpolation), and the frame differs from frame 0's view."""
    a, b, target = np.array([-0.8, 0.6, 2.4]), np.array([0.8, 0.2, 2.0]), np.zeros(3) - 0.5
    path = ((0, *a, *target), (4, *b, *target))
    # direct light only, 16²: enough to tell two views apart
    r = FrameRenderer(dataclasses.replace(TINY, frames=3, camera_path=path, width=16, height=16,
                                          vpls=0, candidates=1, threshold_map=False))
    r.crowd.set_camera(2)
    ray, _ = r.scene.sensors()[0].sample_ray(0.0, 0.5, mi.Point2f(0.5, 0.5), mi.Point2f(0.5))
    o, d = np.array(ray.o).ravel(), np.array(ray.d).ravel()
    # rays start on the near plane (0.01 ahead of the camera's origin), along d
    mid = 0.5 * (a + b)
    assert np.allclose(o, mid + 0.01 * d, atol=1e-5)
    assert np.allclose(d, (target - mid) / np.linalg.norm(target - mid), atol=1e-5)
    assert not np.array_equal(r.render(2).rgb, r.render(0).rgb)
    with pytest.raises(ValueError, match="camera_path"):
        CrowdConfig(camera_path=((0, *a, *target),)).validate()


# -- moving lights --------------------------------------------------------------------------
def test_light_moves_along_its_keyframes():
    """The ceiling light (named by its shape's id) from x = -0.6 at frame 0 to 0.2 at frame 2:
    at frame 1 the direct layer (16²) matches Mitsuba's direct lighting (path, max_depth 2,
    128 spp) of the scene as the crowd placed it — mean and left/right balance, which differs
    from the balance with the light at frame 0's place (128 spp over 8 columns: noise well
    under the 5% tolerance) — and the light's shape stands at x = -0.2. The
    direct light set is rebuilt when the light moved (frame 2) and not for frame 3 (held after
    the last keyframe), and frame 1 rendered again is the same bit for bit."""
    keys = ((0, -0.6, 0.998, 0.0), (2, 0.2, 0.998, 0.0))
    config = dataclasses.replace(TINY, frames=4, width=16, height=16, vpls=0, candidates=1,
                                 threshold_map=False, light_paths=(("light", keys),))
    r = FrameRenderer(config)
    lum = lambda img: img @ [0.2126, 0.7152, 0.0722]
    balance = lambda img: lum(img[:, :8]).mean() / lum(img[:, 8:]).mean()
    first = r.render(1)
    light = r.scene.emitters()[0].get_shape()
    assert np.allclose(np.array(light.bbox().center()).ravel(), [-0.2, 0.998, 0], atol=1e-5)
    ref = assert_nontrivial(_path(r, 2, 128))
    ours = first.layers["direct"]
    assert lum(ours).mean() == pytest.approx(lum(ref).mean(), rel=0.04)
    assert balance(ours) == pytest.approx(balance(ref), rel=0.05)
    moves, built = r.crowd.lights.moves, r.direct_lights
    r.render(2)
    assert r.crowd.lights.moves == moves + 1 and r.direct_lights is not built
    built = r.direct_lights
    r.render(3)
    assert r.crowd.lights.moves == moves + 1 and r.direct_lights is built
    assert np.array_equal(r.render(1).rgb, first.rgb)
    r.crowd.lights.place(0)
    assert abs(balance(_path(r, 2, 128)) - balance(ref)) > 0.15 * balance(ref)
    with pytest.raises(ValueError, match="no emitter 'lamp'"):
        FrameRenderer(dataclasses.replace(config, light_paths=(("lamp", keys),)))
    with pytest.raises(ValueError, match="light_paths"):
        dataclasses.replace(config, light_paths=(("light", ((0, 1.0),)),)).validate()
