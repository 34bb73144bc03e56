"""Bad input gets a clear error naming the problem, never a crash or a NaN image."""
import mitsuba as mi
import numpy as np
import pytest

import lightcuts
import lightcuts.tools.cli as cli
from scenes import area_rect, diffuse, perspective, point_light, scene


def test_unknown_emitter_at_render():
    d = scene({"type": "linear"}, perspective(8), light=point_light(),
              lamp={"type": "rectangle", "emitter": {"type": "directionalarea"}})
    s = lightcuts.load_dict(d)
    with pytest.raises(ValueError, match="DirectionalArea.*not supported"):
        lightcuts.render(s)


def test_scene_without_emitters():
    s = lightcuts.load_dict(scene({"type": "linear"}, perspective(8),
                                  floor={"type": "rectangle", "bsdf": diffuse()}))
    with pytest.raises(ValueError, match="no emitters"):
        lightcuts.render(s)


@pytest.mark.parametrize("params,name", [
    ({"area_samples": 0}, "area_samples"), ({"env_samples": -3}, "env_samples"),
    ({"seed": -1}, "seed"), ({"max_depth": 0}, "max_depth"), ({"batch_size": 0}, "batch_size"),
    ({"area_samples": 1.5}, "area_samples"), ({"stats": 1}, "stats"),
    ({"area_sample": 10}, "area_sample"),  # a typo is not silently ignored
])
def test_bad_parameters_are_refused_at_load(params, name):
    with pytest.raises(ValueError, match=name):
        lightcuts.load_dict({"type": "linear", **params})


def test_mitsuba_loader_message_names_the_parameter():
    """Through mi.load_string (no lightcuts helper) the message still names the parameter."""
    xml = ('<scene version="3.0.0"><integrator type="linear">'
           '<integer name="area_samples" value="-2"/></integrator></scene>')
    with pytest.raises(RuntimeError, match="area_samples"):
        mi.load_string(xml)


def test_missing_scene_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.xml"):
        lightcuts.load_file(str(tmp_path / "nope.xml"))
    assert cli.main(["render", str(tmp_path / "nope.xml"), "-o", str(tmp_path / "x.exr")]) == 2


def test_zero_radiance_area_light_renders_black_not_nan():
    d = scene({"type": "linear"}, perspective(8), light=area_rect(radiance=(0, 0, 0)),
              floor={"type": "rectangle", "bsdf": diffuse(),
                     "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], -90)})
    img = np.array(lightcuts.render(lightcuts.load_dict(d)))
    assert np.isfinite(img).all() and img.max() == 0
