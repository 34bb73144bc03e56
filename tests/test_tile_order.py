"""Lightcuts refines its lanes in pixel tiles (:mod:`lightcuts.cut.tiles`, the render loop's
``TILE_LANES``) and the image, its statistics included, is the same to the bit as with the
lanes in Mitsuba's row order: each lane's cut depends on its own inputs only. Bitwise
equality is the strongest check there is; the scene is made so that it would catch a lane
whose inputs or results were moved to another lane (shadows, a glossy ball whose plastic coat
sends a second shading wave, a mirror's delta chain, VPLs, a per-pixel threshold map, emission
samples, batches that split tiles, reconstruction cuts borrowing by pixel)."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import lightcuts
from lightcuts.cut import tiles
from tests import scenes as S
from tests.scenes import assert_nontrivial

RES = 12


def test_tile_order_is_a_permutation_into_tiles():
    """The permutation lists every lane once, a tile's lanes together (the first four rows of
    a 12-wide image: three 4 × 4 tiles, left to right), a pixel's several lanes in their own
    order; :class:`tiles.TileOrder` gathers into that order and back."""
    order = np.array(tiles.tile_order(mi.UInt32(np.arange(RES * 8, dtype=np.uint32)), RES))
    assert sorted(order) == list(range(RES * 8))
    x, y = order % RES, order // RES
    for t in range(3):
        run = slice(16 * t, 16 * t + 16)
        assert set(x[run] // 4) == {t} and set(y[run] // 4) == {0}
    assert tiles.tile_shape(1, 16) == (4, 4) and tiles.tile_shape(4, 16) == (2, 2)
    assert tiles.tile_shape(1, 32) == (8, 4) and tiles.tile_shape(16, 16) == (1, 1)
    pixel = np.repeat(np.arange(RES * 4, dtype=np.uint32), 4)  # 4 lanes a pixel
    t = tiles.TileOrder(mi.UInt32(pixel), RES, 4)
    lane = mi.UInt32(np.arange(len(pixel), dtype=np.uint32))
    moved = np.array(t.tiled(lane))
    assert np.all(np.diff(moved[:4]) == 1) and set(pixel[moved[:16]]) == {0, 1, RES, RES + 1}
    assert np.array_equal(np.array(t.back(t.tiled(lane))), np.array(lane))


def scene_dict():
    content = S.objects_on_floor()
    content["ball"]["bsdf"] = {"type": "plastic",
                               "diffuse_reflectance": {"type": "rgb", "value": [0.2, 0.4, 0.7]}}
    content["mirror"] = {"type": "sphere", "center": [-0.2, 0.2, 0.7], "radius": 0.2,
                         "bsdf": {"type": "conductor"}}
    return S.scene({"type": "lightcuts"}, S.perspective(RES, origin=(0.3, 1.6, 2.6), spp=4),
                   lamp=S.area_rect(center=(0.2, 1.4, 0.6), size=0.5, radiance=(6, 5, 4)),
                   bulb=S.point_light(pos=(-0.8, 1.2, 0.9), intensity=(1.0, 1.2, 1.5)),
                   **content)


SETTINGS = {
    "vpls, threshold map, emission samples, 4 spp in batches of 30 pixels":
        (4, {"vpls": 64, "area_samples": 256, "emission_spp": 4, "batch_size": 120}, True),
    "reconstruction, 1 spp": (1, {"reconstruction": True, "area_samples": 256}, False),
}


@pytest.mark.parametrize("name", SETTINGS)
def test_tiles_render_the_same_bits(name):
    spp, params, threshold_map = SETTINGS[name]
    scene = lightcuts.load_dict(scene_dict())
    out, seen = {}, []
    for tiled in (False, True):
        integ = lightcuts.load_dict({"type": "lightcuts", "stats": True, **params})
        integ.TILE_LANES = tiled
        if threshold_map:
            rng = np.random.default_rng(3)
            integ.set_threshold_map(rng.uniform(0.005, 0.05, (RES, RES)))
        if tiled:
            shade = integ.shade

            def record(scene, si, bsdf, active, pixel):
                seen.append(np.array(pixel))
                return shade(scene, si, bsdf, active, pixel)
            integ.shade = record
        out[tiled] = np.array(lightcuts.render(scene, integrator=integ, spp=spp))
    assert_nontrivial(out[False], "the row-order image")
    assert out[False].shape[-1] == 5 and out[False][..., 3].max() > 1  # cut_size was written
    assert np.array_equal(out[False].view(np.uint32), out[True].view(np.uint32))
    # ... and the lanes were really moved: the first shading wave's begin with a tile.
    first = seen[0]
    w, h = tiles.tile_shape(spp)
    head = first[:16]
    assert set(head % RES // w) == {0} and set(head // RES // h) == {0}, head
    assert len(set(head)) == 16 // spp
    assert not np.all(np.diff(first.astype(np.int64)) >= 0)
    dr.sync_thread()
