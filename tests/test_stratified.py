"""light_tree_path with Mitsuba's stratified and low-discrepancy samplers
(plugins/light_tree_path.py): it draws the sampler's dimensions as Mitsuba's ``path`` does —
per vertex one 2D sample for the emitter choice and the point on the emitter (the tree's
descent rescales its x), then the BSDF's 1D and 2D, then Russian roulette's 1D — so
stratification pays as it does for ``path``.

- One emitter: the tree's choice is certain, and the image is ``path``'s to float rounding
  with every sampler (measured: 1e-8 of the peak; with the tree's choice drawn from a 1D
  dimension of its own, as before, it differed by 4–7e-3: the noise itself).
- Four area lights of different power: light_tree_path's relMSE against a high-spp ``path``
  reference, at equal spp and with the same sampler, is at most ``FACTOR`` × path's.
  Measured (16², 16 spp, 25 for orthogonal, 6 seeds): 0.55–0.74× path's with the four
  samplers (0.61× with ``independent``). An estimator that ignored the sampler's strata
  would keep its independent-sampling relMSE, 1.8–4× path's stratified ones here, so 1.0
  fails it while leaving room for the noise of six seeds' means (~15% relative).
"""
import mitsuba as mi
import numpy as np
import pytest

import lightcuts
from scenes import assert_nontrivial, floor_wall_cube, perspective, rel_mse

T = mi.ScalarTransform4f
SAMPLERS = ("stratified", "multijitter", "orthogonal", "ldsampler")
#: orthogonal needs the square of a prime (it rounds 16 to 25)
SPP = {"orthogonal": 25}
FACTOR = 1.0
SEEDS = 6


def _lamp(x, z, rgb):
    return {"type": "rectangle", "to_world": T().translate([x, 2.0, z]).rotate([1, 0, 0], 90)
            .scale(0.25), "emitter": {"type": "area", "radiance": {"type": "rgb", "value": rgb}}}


def lamps_scene(integrator, sampler, spp, res=16, lamps=4):
    """A floor, a wall and a cube under ``lamps`` (1 to 4) rectangle lights of unequal power."""
    d = {"type": "scene", "integrator": {"type": integrator},
         "sensor": perspective(res, origin=(0, 1.5, 4.0), target=(0, 0.5, 0), spp=spp),
         **floor_wall_cube()}
    for i, (x, rgb) in enumerate([(-1.2, (8, 8, 6)), (0.0, (3, 4, 8)), (1.2, (10, 5, 3)),
                                  (0.6, (1, 1, 1))][:lamps]):
        d[f"lamp{i}"] = _lamp(x, 0.3 * i, rgb)
    d["sensor"]["sampler"] = {"type": sampler, "sample_count": spp}
    return lightcuts.load_dict(d)


@pytest.mark.parametrize("sampler", ("independent",) + SAMPLERS)
def test_one_emitter_renders_paths_image(sampler):
    spp = SPP.get(sampler, 16)
    a, b = (np.array(lightcuts.render(lamps_scene(i, sampler, spp, res=12, lamps=1), seed=3))
            for i in ("path", "light_tree_path"))
    assert_nontrivial(a, "path")
    np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-6)


@pytest.fixture(scope="module")
def reference():
    ref = np.array(lightcuts.render(lamps_scene("path", "independent", 2048)))
    return assert_nontrivial(ref)


@pytest.mark.parametrize("sampler", SAMPLERS)
def test_stratification_pays_as_for_path(sampler, reference):
    spp = SPP.get(sampler, 16)
    err = {}
    for integrator in ("path", "light_tree_path"):
        s = lamps_scene(integrator, sampler, spp)
        err[integrator] = np.mean([rel_mse(np.array(lightcuts.render(s, seed=k)), reference)
                                   for k in range(SEEDS)])
    assert err["light_tree_path"] <= FACTOR * err["path"], err
