"""Participating media are refused by the light-set integrators, never rendered as vacuum.

The point lights carry no light through a medium and shadow rays do not attenuate, so a scene
with a ``homogeneous`` or ``heterogeneous`` medium — on a shape's interior or exterior, on the
sensor, on an emitter — is refused with one line naming the medium and where it sits: at
``lightcuts.load_*`` when the scene's own integrator is one of them, at render when the
integrator is passed to ``mi.render``, and by the CLI with exit status 2.
"""
import logging

import mitsuba as mi
import pytest

import lightcuts
import lightcuts.tools.cli as cli
from scenes import area_rect, diffuse, floor, perspective, scene

LIGHT_SET = ("linear", "ward", "lightcuts", "stochastic_lightcuts")
FOG = {"type": "homogeneous", "id": "fog", "sigma_t": 0.5, "albedo": 0.8}


def _box_scene(integrator, **medium_sites):
    """A floor and a diffuse cube under an area light; ``medium_sites`` puts the fog on the
    cube's ``interior``/``exterior`` or on the ``sensor``."""
    sensor = perspective(8)
    if medium_sites.pop("sensor", False):
        sensor["medium"] = FOG
    cube = {"type": "cube", "to_world": mi.ScalarTransform4f().translate([0, 0.3, 0]).scale(0.3),
            "bsdf": diffuse(), **{side: FOG for side in medium_sites}}
    return scene({"type": integrator}, sensor, light=area_rect(), floor=floor(), cube=cube)


@pytest.mark.parametrize("integrator", LIGHT_SET)
def test_medium_refused_at_load(integrator):
    with pytest.raises(ValueError, match=rf"^{integrator}: participating medium 'fog' "
                       r"\(homogeneous\) on the interior of shape 'cube' is not supported"):
        lightcuts.load_dict(_box_scene(integrator, interior=True))


@pytest.mark.parametrize("site,where", [("exterior", "the exterior of shape 'cube'"),
                                        ("sensor", "sensor 'sensor'")])
def test_medium_site_is_named(site, where):
    with pytest.raises(ValueError, match=f"on {where} is not supported"):
        lightcuts.load_dict(_box_scene("lightcuts", **{site: True}))


def test_heterogeneous_refused_at_render():
    """Loaded through Mitsuba with another integrator, refused when ours renders it."""
    d = _box_scene("path")
    d["cube"]["interior"] = {"type": "heterogeneous", "id": "smoke",
                             "sigma_t": {"type": "constvolume", "value": 1.0}}
    s = mi.load_dict(d)
    for integrator in LIGHT_SET:
        with pytest.raises(ValueError, match=rf"^{integrator}: participating medium 'smoke' "
                           r"\(heterogeneous\)"):
            lightcuts.render(s, integrator=lightcuts.load_dict({"type": integrator}))


def test_scene_without_medium_loads():
    """The check refuses media only: the same scene without the fog loads and renders."""
    img = lightcuts.render(lightcuts.load_dict(_box_scene("lightcuts")))
    assert float(mi.TensorXf(img).numpy().max()) > 0


def test_cli_one_line_exit_status_2(tmp_path, capsys, caplog):
    xml = tmp_path / "fog.xml"
    xml.write_text(
        '<scene version="3.0.0"><default name="integrator" value="lightcuts"/>'
        '<integrator type="$integrator"/>'
        '<medium type="homogeneous" id="fog"><float name="sigma_t" value="0.5"/></medium>'
        '<sensor type="perspective"><film type="hdrfilm"><integer name="width" value="8"/>'
        '<integer name="height" value="8"/></film></sensor>'
        '<emitter type="point"><point name="position" x="0" y="2" z="0"/></emitter>'
        '<shape type="sphere" id="ball"><ref name="interior" id="fog"/>'
        '<bsdf type="null"/></shape></scene>')
    with caplog.at_level(logging.ERROR, logger="lightcuts"):
        assert cli.main(["render", str(xml), "-o", str(tmp_path / "x.exr")]) == 2
        # The scene's own integrator is Mitsuba's: refused when linear renders it.
        assert cli.main(["render", str(xml), "-D", "integrator=path", "--integrator",
                         "linear", "-o", str(tmp_path / "x.exr")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "lightcuts: error: lightcuts: participating medium 'fog' (homogeneous) on the "
        "interior of shape 'ball' is not supported: lightcuts' integrators have no "
        "volumetric transport (use Mitsuba's volpath)",
        "lightcuts: error: linear: participating medium 'fog' (homogeneous) on the "
        "interior of shape 'ball' is not supported: lightcuts' integrators have no "
        "volumetric transport (use Mitsuba's volpath)"]
    assert not caplog.records  # said once, not logged besides


def test_a_medium_inside_a_shapegroup_is_refused():
    """A medium on a shape that only an instance shows (the shape lives in a shapegroup, not
    in ``scene.shapes()``) is found too."""
    T = mi.ScalarTransform4f
    d = {"type": "scene", "integrator": {"type": "lightcuts"},
         "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 8, "height": 8}},
         "group": {"type": "shapegroup",
                   "ball": {"type": "sphere", "radius": 0.3, "bsdf": {"type": "null"},
                            "interior": {"type": "homogeneous", "id": "fog"}}},
         "copy": {"type": "instance", "shapegroup": {"type": "ref", "id": "group"},
                  "to_world": T().translate([0, 0, 3])},
         "lamp": {"type": "point", "position": [0, 1, 0]}}
    with pytest.raises(ValueError, match="participating medium 'fog' \\(homogeneous\\)"):
        lightcuts.load_dict(d)
