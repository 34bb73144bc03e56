"""Glossy accuracy (issue 10): Lightcuts against the exact linear sum over the same light set
on scenes/glossy_plates.xml — near-specular roughplastic plates (alpha 0.005–0.1) under five
small sphere lights — for both representatives: the error criterion of the Lightcuts issue
(≥ 99% of the lit pixels within 2 × threshold) at 2%, and the error falls with the threshold."""
import pathlib

import numpy as np
import pytest

import lightcuts
from scenes import assert_nontrivial

SCENE = str(pathlib.Path(__file__).parents[1] / "scenes" / "glossy_plates.xml")
LUM = np.array([0.212671, 0.715160, 0.072169])
RES = 40
COMMON = {"area_samples": 8192}


def luminance(params):
    scene = lightcuts.load_file(SCENE, res=RES, spp=1)
    img = np.array(lightcuts.render(scene, integrator=lightcuts.load_dict({**COMMON, **params})))
    assert np.isfinite(img).all()
    return img[..., :3] @ LUM


@pytest.fixture(scope="module")
def linear():
    return assert_nontrivial(luminance({"type": "linear"}), "linear", min_lit=RES * RES // 4)


def relative_errors(img, ref):
    lit = ref > 1e-3 * ref.mean()
    return np.abs(img - ref)[lit] / ref[lit]


@pytest.mark.parametrize("representative", ["random", "brightest"])
def test_criterion_and_convergence(linear, representative):
    errors = {}
    for t in (0.02, 0.005):
        img = luminance({"type": "lightcuts", "threshold": t, "representative": representative})
        errors[t] = relative_errors(img, linear)
    within = (errors[0.02] <= 2 * 0.02).mean()
    assert within >= 0.99, f"{100 * within:.2f}% within 4%, p99 {np.percentile(errors[0.02], 99):.4f}"
    assert errors[0.005].mean() < errors[0.02].mean()
