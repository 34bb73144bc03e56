"""The crowd's ground in scenes as downloaded (crowd/ground.py, crowd/walkable.py): found with no
shape ids, named by index or file name, in a z-up scene, and furniture that agents walk around.

The scenes are written here: a room in the style of Mitsuba's ``cbox.xml`` (no ids, the floor
an OBJ file, two blocks standing on it, an area light in the ceiling), y-up or z-up.
"""
import dataclasses

import mitsuba as mi
import numpy as np
import pytest

from crowd.config import CrowdConfig
from crowd.frame import FrameRenderer
from crowd.motion import simulate
from crowd.scene import CrowdScene
from scenes import assert_nontrivial

#: the two blocks' footprints (x0, x1, z0, z1) in the ground frame; 0.5 high, on the floor
BLOCKS = ((-0.7, -0.2, -0.6, -0.1), (0.25, 0.65, 0.1, 0.55))


def _quad_obj(path):
    # the floor [-1, 1]² at height 0, normal up (counter-clockwise seen from above)
    path.write_text("v -1 0 -1\nv 1 0 -1\nv 1 0 1\nv -1 0 1\nf 1 4 3\nf 1 3 2\n")


def room(tmp_path, up="y") -> str:
    """A room of unnamed shapes; ``up="z"`` turns the whole scene (and camera) z-up."""
    _quad_obj(tmp_path / "floor_mesh.obj")
    turn = '<rotate x="1" angle="90"/>' if up == "z" else ""
    cam_up = "0, 0, 1" if up == "z" else "0, 1, 0"
    origin = "0, -3.2, 1.4" if up == "z" else "0, 1.4, 3.2"
    blocks = "".join(
        f'<shape type="cube"><transform name="to_world"><scale x="{(x1 - x0) / 2}" y="0.25" '
        f'z="{(z1 - z0) / 2}"/><translate x="{(x0 + x1) / 2}" y="0.25" z="{(z0 + z1) / 2}"/>'
        f'{turn}</transform></shape>' for x0, x1, z0, z1 in BLOCKS)
    xml = f"""<scene version="3.0.0">
    <sensor type="perspective"><float name="fov" value="60"/>
        <transform name="to_world"><lookat origin="{origin}" target="0, 0, 0" up="{cam_up}"/></transform>
    </sensor>
    <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="90"/><translate y="2"/>{turn}</transform></shape>
    <shape type="obj"><string name="filename" value="floor_mesh.obj"/><transform name="to_world">{turn}</transform></shape>
    {blocks}
    <shape type="rectangle"><transform name="to_world"><scale value="0.3"/><rotate x="1" angle="90"/><translate y="1.99"/>{turn}</transform>
        <emitter type="area"><rgb name="radiance" value="12"/></emitter></shape>
</scene>"""
    path = tmp_path / f"room_{up}.xml"
    path.write_text(xml)
    return str(path)


CONFIG = CrowdConfig(agents=20, width=16, height=16, frames=2, vpls=200, area_samples=256,
                     mlaa=False)


def test_ground_found_without_ids(tmp_path):
    """No ids: the floor mesh (index 1) is the largest upward-facing surface, although the
    ceiling lies above it on every downward ray; --region names it by index or file name."""
    config = dataclasses.replace(CONFIG, scene=room(tmp_path))
    auto = CrowdScene(config).region
    assert (auto.x0, auto.x1, auto.z0, auto.z1, auto.y, auto.up) == pytest.approx(
        (-1, 1, -1, 1, 0, "y"))
    for name in ("1", "floor_mesh.obj"):
        assert CrowdScene(dataclasses.replace(config, region=name)).region == auto
    # the block (index 2) is a region too; a name that is no shape lists them all
    assert CrowdScene(dataclasses.replace(config, region="2", obstacles=False)).region.y == \
        pytest.approx(0.5)
    with pytest.raises(ValueError, match=r"region 'sofa'.*1 \(floor_mesh.obj\), 2 \(cube\)"):
        CrowdScene(dataclasses.replace(config, region="sofa"))
    # the light (index 4) as the ground: the ceiling is within the agents' height everywhere
    with pytest.raises(ValueError, match="no free ground"):
        CrowdScene(dataclasses.replace(config, region="4"))


def test_z_up_scene(tmp_path):
    """The camera's up vector (+z) gives the up axis; agents stand on the floor along z (a ray
    down -z onto each agent's centre hits its top at 1.6 radii) and the frame is lit."""
    r = FrameRenderer(dataclasses.replace(CONFIG, scene=room(tmp_path, "z")))
    region = r.crowd.region
    assert region.up == "z" and region.y == pytest.approx(0.0, abs=1e-6)
    pos, heading, _, _ = r.pose(0)
    r.crowd.pose(pos, heading)
    # ground frame (x, z) -> world (x, -z) in a z-up scene
    o = mi.Point3f(mi.Float(pos[:, 0]), mi.Float(-pos[:, 1]), mi.Float(np.full(len(pos), 1.5)))
    si = r.scene.ray_intersect(mi.Ray3f(o, mi.Vector3f(0, 0, -1)))
    assert np.array_equal(np.array(r.crowd.agent_of(si.prim_index)), np.arange(len(pos)))
    assert np.allclose(np.array(si.p.z), 1.6 * r.crowd.radius, atol=1e-5)
    f = r.render(0)
    assert_nontrivial(f.rgb, "z-up frame")
    assert f.stats["vpls_dynamic"] > 0 and f.layers["indirect"].mean() > 0
    with pytest.raises(ValueError, match="up"):
        FrameRenderer(dataclasses.replace(CONFIG, up="x"))


def _distance_to_box(p, box):
    x0, x1, z0, z1 = box
    dx = np.maximum(np.maximum(x0 - p[..., 0], p[..., 0] - x1), 0)
    dz = np.maximum(np.maximum(z0 - p[..., 1], p[..., 1] - z1), 0)
    return np.hypot(dx, dz)


def test_agents_walk_around_furniture(tmp_path):
    """40 agents for 48 frames (2 s, about a region's width walked) in the room with two
    blocks: no centre inside a block, no agent's disc overlapping one or another agent's, in
    any frame; without the occupancy grid, agents do walk through them (the test can fail)."""
    config = dataclasses.replace(CONFIG, scene=room(tmp_path), agents=40, frames=48)
    crowd = CrowdScene(config)
    assert crowd.walkable is not None and 0.6 < crowd.walkable.free_fraction < 0.95
    motion = config.motion()
    t = simulate(config.agents, crowd.region, crowd.radius, motion, 0, config.frames,
                 crowd.walkable)
    for box in BLOCKS:
        d = _distance_to_box(t.position, box)
        assert d.min() >= crowd.radius, (box, d.min() / crowd.radius)
    # nor each other (contacts are resolved to 0.1%; the last obstacle projection may undo a
    # little of that in a jam against a block: 120 frames measured 0.999 · 2r)
    pair = np.linalg.norm(t.position[:, :, None] - t.position[:, None], axis=-1)
    assert (pair + np.eye(config.agents) * 9).min() >= 0.99 * 2 * crowd.radius
    blind = simulate(config.agents, crowd.region, crowd.radius, motion, 0, config.frames)
    assert min(_distance_to_box(blind.position, b).min() for b in BLOCKS) == 0.0
    # the crowd keeps moving (not stuck against the blocks)
    assert np.median(np.linalg.norm(t.position[-1] - t.position[0], axis=1)) > crowd.radius
