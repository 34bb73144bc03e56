"""Small programmatic test scenes (Python dicts for ``mi.load_dict``)."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

T = mi.ScalarTransform4f


def diffuse(rgb=(0.8, 0.8, 0.8)):
    return {"type": "diffuse", "reflectance": {"type": "rgb", "value": list(rgb)}}


def ortho_down(res: int, half: float = 1.0, height: float = 5.0, spp: int = 4):
    """Orthographic camera looking straight down at the plane y=0, seeing [-half, half]²;
    pixel (i, j) sees x = -half + (j+0.5)·2half/res, z = -half + (i+0.5)·2half/res."""
    return {"type": "orthographic",
            "to_world": T().look_at(origin=[0, height, 0], target=[0, 0, 0], up=[0, 0, -1])
            .scale([half, half, 1]),
            "sampler": {"type": "independent", "sample_count": spp},
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}}


def perspective(res: int, origin=(0, 2.5, 4.0), target=(0, 0, 0), spp: int = 4, fov=45):
    return {"type": "perspective", "fov": fov,
            "to_world": T().look_at(origin=list(origin), target=list(target), up=[0, 1, 0]),
            "sampler": {"type": "independent", "sample_count": spp},
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}}


def floor(size: float = 2.0, bsdf=None):
    return {"type": "rectangle", "to_world": T().rotate([1, 0, 0], -90).scale(size),
            "bsdf": bsdf or diffuse()}


def floor_wall_cube() -> dict:
    """A floor, a back wall and a cube, three diffuse colours (the light-tree tests' room)."""
    return {
        "floor": {"type": "rectangle", "to_world": T().rotate([1, 0, 0], -90).scale(3),
                  "bsdf": diffuse((0.6, 0.6, 0.6))},
        "wall": {"type": "rectangle", "to_world": T().translate([0, 1.5, -1.5]).scale(3),
                 "bsdf": diffuse((0.5, 0.6, 0.7))},
        "cube": {"type": "cube", "to_world": T().translate([-0.6, 0.35, 0]).scale(0.35),
                 "bsdf": diffuse((0.7, 0.5, 0.3))}}


def objects_on_floor(bsdf=None):
    """A floor, a cube and a sphere: geometry that casts shadows."""
    return {
        "floor": floor(2.0, bsdf),
        "cube": {"type": "cube", "to_world": T().translate([-0.5, 0.3, 0]).scale(0.3),
                 "bsdf": diffuse((0.7, 0.3, 0.2))},
        "ball": {"type": "sphere", "center": [0.5, 0.35, 0.2], "radius": 0.35,
                 "bsdf": diffuse((0.2, 0.5, 0.7))},
    }


def scene(integrator, sensor, **content):
    return {"type": "scene", "integrator": integrator, "sensor": sensor, **content}


def point_light(pos=(0.3, 2.0, 0.2), intensity=(4.0, 3.0, 2.0)):
    return {"type": "point", "position": list(pos),
            "intensity": {"type": "rgb", "value": list(intensity)}}


def spot_light(origin=(0.0, 2.0, 0.5), target=(0.0, 0.0, 0.0), intensity=(6.0, 6.0, 5.0),
               cutoff=30.0, beam=20.0):
    d = np.subtract(target, origin)
    up = [0, 0, 1] if abs(d[1]) > 0.9 * np.linalg.norm(d) else [0, 1, 0]
    return {"type": "spot", "cutoff_angle": cutoff, "beam_width": beam,
            "to_world": T().look_at(origin=list(origin), target=list(target), up=up),
            "intensity": {"type": "rgb", "value": list(intensity)}}


def directional_light(direction=(0.3, -1.0, -0.4), irradiance=(1.0, 0.9, 0.8)):
    return {"type": "directional", "direction": list(direction),
            "irradiance": {"type": "rgb", "value": list(irradiance)}}


def area_rect(center=(0, 1.5, 0), size=0.4, radiance=(5.0, 5.0, 5.0), texture=None):
    rad = texture if texture is not None else {"type": "rgb", "value": list(radiance)}
    return {"type": "rectangle",
            "to_world": T().translate(list(center)).rotate([1, 0, 0], 90).scale(size),
            "emitter": {"type": "area", "radiance": rad}}


def bitmap_texture(data: np.ndarray, filter_type="nearest"):
    return {"type": "bitmap", "bitmap": mi.Bitmap(np.ascontiguousarray(data, np.float32)),
            "raw": True, "filter_type": filter_type}


def smooth_envmap(h=32, w=64):
    """A smooth HDR sky: bright blue top, warm glow around one azimuth, dark ground."""
    v = (np.arange(h) + 0.5) / h
    u = (np.arange(w) + 0.5) / w
    theta, phi = np.meshgrid(np.pi * v, 2 * np.pi * u, indexing="ij")
    up = np.cos(theta)
    glow = np.exp(2.0 * (np.cos(phi - 1.0) - 1.0)) * np.clip(1.2 - up, 0, None)
    sky = np.stack([0.3 + 0.5 * glow, 0.5 + 0.3 * glow, 1.0 + 0.1 * glow], -1)
    sky *= np.where(up > 0, 1.0 + up, 0.15)[..., None]
    return sky.astype(np.float32)


def envmap(data: np.ndarray, scale: float = 1.0):
    return {"type": "envmap", "bitmap": mi.Bitmap(data), "scale": scale}


def envmap_integral(data: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """∫ L dω over the sphere of a lat-long map (Mitsuba's envmap interpolates bilinearly,
    so integrate the bilinear reconstruction finely)."""
    h, w, _ = data.shape
    # upsample bilinearly (periodic in u, clamped in v) by 8 and integrate with sin θ
    k = 8
    v = (np.arange(h * k) + 0.5) / (h * k) * h - 0.5
    u = (np.arange(w * k) + 0.5) / (w * k) * w - 0.5
    v0 = np.clip(np.floor(v).astype(int), 0, h - 1)
    v1 = np.clip(v0 + 1, 0, h - 1)
    fv = np.clip(v - np.floor(v), 0, 1)
    fv = np.where(v < 0, 0, fv)
    u0 = np.floor(u).astype(int) % w
    u1 = (u0 + 1) % w
    fu = u - np.floor(u)
    rows = data[v0] * (1 - fv)[:, None, None] + data[v1] * fv[:, None, None]
    img = rows[:, u0] * (1 - fu)[None, :, None] + rows[:, u1] * fu[None, :, None]
    theta = np.pi * (np.arange(h * k) + 0.5) / (h * k)
    dw = (np.pi / (h * k)) * (2 * np.pi / (w * k)) * np.sin(theta)
    return scale * (img * dw[:, None, None]).sum((0, 1))


def render(scene_dict, spp=None, seed=0):
    import lightcuts

    s = lightcuts.load_dict(scene_dict)
    img = lightcuts.render(s, spp=spp or 0, seed=seed)
    return np.array(img), s


LUMINANCE = np.array([0.212671, 0.715160, 0.072169])


def assert_nontrivial(img, what="reference", min_lit=1):
    """Asserts that an image used as a reference is worth comparing against: finite, at least
    ``min_lit`` pixels with luminance > 0, and not constant (an all-black or flat regression in
    the reference *and* the image under test would otherwise pass any relative comparison).
    ``img``: (..., ≥3) RGB(+AOV) pixels, or luminance already (a 2-D or 1-D array). Returns the
    image, so that ``ref = assert_nontrivial(render(...))`` reads as one step."""
    a = np.asarray(img, np.float64)
    y = a[..., :3] @ LUMINANCE if a.ndim >= 3 and a.shape[-1] >= 3 else a
    assert np.isfinite(y).all(), f"{what} has NaN or Inf pixels"
    lit = int((y > 0).sum())
    assert lit >= min_lit, f"{what} is unlit: {lit} pixels with luminance > 0 (want ≥ {min_lit})"
    assert y.max() - y.min() > 1e-6 * max(abs(y).max(), 1e-30), \
        f"{what} is constant (luminance {y.max():.3g} everywhere)"
    return img


def rel_mse(a, ref, eps=1e-3):
    a, ref = np.asarray(a, np.float64)[..., :3], np.asarray(ref, np.float64)[..., :3]
    return float(np.mean((a - ref) ** 2 / (ref ** 2 + eps)))


class UserBsdf(mi.BSDF):
    """A user's own BSDF plugin (Lambert with a cosine-lobe sheen) that lightcuts refuses."""

    def __init__(self, props):
        super().__init__(props)
        self.m_flags = mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide
        self.m_components = [self.m_flags]

    def eval(self, ctx, si, wo, active=True):
        cos_o, cos_i = mi.Frame3f.cos_theta(wo), mi.Frame3f.cos_theta(si.wi)
        value = (0.5 / dr.pi) * (1.0 + dr.square(dr.maximum(dr.dot(-wo, si.wi), 0.0))) * cos_o
        return dr.select(active & (cos_o > 0) & (cos_i > 0), mi.Color3f(0.9, 0.6, 0.3) * value,
                         0.0)

    def pdf(self, ctx, si, wo, active=True):
        return mi.warp.square_to_cosine_hemisphere_pdf(wo)

    def sample(self, ctx, si, sample1, sample2, active=True):
        bs = mi.BSDFSample3f()
        bs.wo = mi.warp.square_to_cosine_hemisphere(sample2)
        bs.pdf = self.pdf(ctx, si, bs.wo, active)
        bs.eta, bs.sampled_type = 1.0, +mi.BSDFFlags.DiffuseReflection
        bs.sampled_component = mi.UInt32(0)  # a vcall may not return an uninitialised field
        return bs, self.eval(ctx, si, bs.wo, active) / dr.maximum(bs.pdf, 1e-8)

    def eval_pdf(self, ctx, si, wo, active=True):
        return self.eval(ctx, si, wo, active), self.pdf(ctx, si, wo, active)

    def to_string(self):
        return "UserBsdf[]"


def register_user_bsdf() -> None:
    """Registers :class:`UserBsdf` as ``type="user_bsdf"``."""
    mi.register_bsdf("user_bsdf", lambda props: UserBsdf(props))


def _area_light(rgb, shape):
    return dict(shape, emitter={"type": "area", "radiance": {"type": "rgb", "value": rgb}})


def shipped_bsdfs() -> dict:
    """One instance of every BSDF Mitsuba ships but ``measured`` (it needs a data file);
    texture paths relative to the repository root."""
    d = diffuse((0.6, 0.4, 0.3))
    tex = {"type": "bitmap", "filename": "scenes/textures/tiles_height.exr", "raw": True}
    ntex = {"type": "bitmap", "filename": "scenes/textures/dimples_normal.exr", "raw": True}
    return {
        "diffuse": d,
        "plastic": {"type": "plastic"},
        "roughplastic": {"type": "roughplastic", "alpha": 0.2},
        "conductor": {"type": "conductor", "material": "Au"},
        "roughconductor": {"type": "roughconductor", "alpha": 0.25},
        "dielectric": {"type": "dielectric"},
        "roughdielectric": {"type": "roughdielectric", "alpha": 0.2},
        "thindielectric": {"type": "thindielectric"},
        "principled": {"type": "principled", "metallic": 0.3, "roughness": 0.4,
                       "spec_trans": 0.2, "clearcoat": 0.5, "sheen": 0.3},
        "principledthin": {"type": "principledthin", "roughness": 0.4, "spec_trans": 0.5},
        "pplastic": {"type": "pplastic", "alpha": 0.2},
        "blendbsdf": {"type": "blendbsdf", "weight": 0.4, "a": d, "b": {"type": "conductor"}},
        "mask": {"type": "mask", "opacity": 0.5, "bsdf": d},
        "twosided": {"type": "twosided", "bsdf": {"type": "roughconductor", "alpha": 0.3}},
        "bumpmap": {"type": "bumpmap", "texture": tex, "scale": 0.5, "bsdf": d},
        "normalmap": {"type": "normalmap", "normalmap": ntex, "bsdf": d},
        "hair": {"type": "hair"},
        "null": {"type": "null"},
    }


def bsdf_grid_scene(res=36, spp=16) -> dict:
    """A 6 × 3 grid of small spheres, one per BSDF, on a floor under two area lights, a point
    light and an environment map."""
    scene = {"type": "scene", "sensor": perspective(res, origin=(0, 4.0, 3.2),
                                                     target=(0, 0, 0), spp=spp, fov=50),
             "floor": {"type": "rectangle", "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], -90).scale(4),
                       "bsdf": diffuse((0.5, 0.5, 0.5))},
             "lamp": _area_light([8, 8, 7], {"type": "rectangle", "to_world": mi.ScalarTransform4f().translate([0, 3, 0])
                                       .rotate([1, 0, 0], 90).scale(0.6)}),
             "bulb": _area_light([30, 20, 10], {"type": "sphere", "center": [2, 1.5, 1],
                                          "radius": 0.1}),
             "point": {"type": "point", "position": [-2, 2, 1],
                       "intensity": {"type": "rgb", "value": [3, 3, 3]}},
             "sky": {"type": "envmap", "filename": "scenes/textures/sky_soft.exr", "scale": 0.2}}
    for k, (name, bsdf) in enumerate(shipped_bsdfs().items()):
        col, row = k % 6, k // 6
        scene[name] = {"type": "sphere", "center": [-2.0 + 0.8 * col, 0.35, -0.9 + 0.9 * row],
                       "radius": 0.33, "bsdf": bsdf}
    return scene
