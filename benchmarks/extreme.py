"""Cost of the stiff and extreme cases against a normal scene (issue: Numerical stability).

    .venv/bin/python benchmarks/extreme.py [--repeats 3] [--res 64]
    .venv/bin/python benchmarks/extreme.py --res 16 --repeats 1 --lights 1000 \
        --area-lights 1000 --many-lights 4000                 # a smoke run, seconds

Per case: lightcuts' mean and max cut size, shadow rays per pixel, the median render time and
its ratio to the normal scene, whether the image is finite, and the mean relative error
against ``linear`` with the same light set (skipped above 1M lights: the 2M-light case at the
defaults). A regression in cost or stability shows as a jump in a row. ``--lights`` sets the
point lights of the synthetic cases (default 20k), ``--area-lights`` the Cornell box's and the
scaled scenes' area samples (default 16k), ``--many-lights`` the last case's (default 2M).
"""
from __future__ import annotations

import argparse
import pathlib
import statistics
import sys
import time

import numpy as np

import lightcuts
from lightcuts.lights.light_set import Kind, LightSet, PointLights

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from scenes import T, floor, ortho_down, scene  # noqa: E402  (the tests' scene builders)
from test_extreme import scaled_scene  # noqa: E402


def lights(kind, pos, inten, axis=None):
    g = PointLights.from_numpy(kind, pos, inten, axis)
    return LightSet({kind: g}, ["bench"], (np.full(3, -2.0), np.full(3, 2.0)))


def count_label(n: int) -> str:
    """16384 -> "16k", 2000000 -> "2M" (the case names' counts)."""
    if n >= 1_000_000:
        return f"{n / 1e6:g}M"
    return f"{n // 1000}k" if n >= 1000 else str(n)


def cases(res, n, area, many):
    """(name, scene, light set or None for the scene's own, integrator parameters) per case:
    n point lights in the synthetic cases, area / many area samples in the Cornell box."""
    rng = np.random.default_rng(0)
    plane = scene({"type": "linear"}, ortho_down(res, spp=1), floor=floor(1.0))
    k = count_label(n)
    cornell = str(ROOT / "scenes" / "cornell_box.xml")
    above = rng.uniform(-1, 1, (n, 3)) * [1, 0.2, 1] + [0, 1.0, 0]
    yield f"normal: Cornell box, {count_label(area)} area lights", \
        lightcuts.load_file(cornell, res=res, spp=1), None, {"area_samples": area}
    yield f"normal: {k} omni lights above a plane", lightcuts.load_dict(plane), \
        lights(Kind.OMNI, above, np.full((n, 3), 1e-3)), {}
    around = rng.uniform(-1, 1, (n, 3)) * [1.2, 0.6, 1.2]
    yield "plane inside the lights' box (half behind)", lightcuts.load_dict(plane), \
        lights(Kind.OMNI, around, np.full((n, 3), 1e-3)), {}
    yield f"{k} coincident lights", lightcuts.load_dict(plane), \
        lights(Kind.OMNI, np.tile([[0.2, 0.8, 0.1]], (n, 1)), np.full((n, 3), 1e-3)), {}
    flip = np.where(rng.uniform(size=n) < 0.5, 1.0, -1.0)[:, None]
    yield "cosine lights, opposite normals", lightcuts.load_dict(plane), \
        lights(Kind.COSINE, above, np.full((n, 3), 1e-3), np.tile([0, -1.0, 0], (n, 1)) * flip), {}
    yield "intensities 1e-8 … 1e8", lightcuts.load_dict(plane), \
        lights(Kind.OMNI, above, np.repeat(10.0 ** rng.uniform(-8, 8, (n, 1)), 3, 1)), {}
    close = np.column_stack([rng.uniform(-1, 1, n), np.full(n, 1e-6), rng.uniform(-1, 1, n)])
    for clamp in (0.0, 0.01):
        yield f"VPLs 1e-6 above the receiver, clamp {clamp}", lightcuts.load_dict(plane), \
            lights(Kind.VPL, close, np.full((n, 3), 1e-4), np.tile([0, -1.0, 0], (n, 1))), \
            {"clamp": clamp}
    roofed = dict(plane, roof={"type": "rectangle", "to_world": T().translate([0, 1.0, 0])
                               .rotate([1, 0, 0], 90).scale(3.0),
                               "bsdf": {"type": "diffuse"}})
    roofed["sensor"] = dict(plane["sensor"], to_world=T().look_at(origin=[0, 0.5, 0],
                                                                 target=[0, 0, 0], up=[0, 0, -1]))
    yield "fully shadowed floor (max_cut 1000)", lightcuts.load_dict(roofed), \
        lights(Kind.OMNI, above + [0, 1.0, 0], np.full((n, 3), 1e-3)), {}
    for scale in (1e-4, 1e4):
        d = scaled_scene(scale, {"type": "linear", "area_samples": area})
        d["sensor"]["film"].update(width=res, height=res)
        yield f"scene scale {scale:g}", lightcuts.load_dict(d), None, {"area_samples": area}
    yield f"{count_label(many)} area lights (Cornell box)", \
        lightcuts.load_file(cornell, res=res, spp=1), None, {"area_samples": many}


def positive(text: str) -> int:
    n = int(text)
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n} is not a positive light count")
    return n


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--lights", type=positive, default=20000,
                    help="point lights of the synthetic cases (default: 20000)")
    ap.add_argument("--area-lights", type=positive, default=16384,
                    help="area samples of the Cornell box and the scaled scenes (default: 16384)")
    ap.add_argument("--many-lights", type=positive, default=2_000_000,
                    help="area samples of the many-lights Cornell box (default: 2000000)")
    args = ap.parse_args()
    print(f"{'case':46s} {'cut':>7s} {'max':>5s} {'rays/px':>8s} {'ms':>8s} {'×normal':>8s} "
          f"{'finite':>6s} {'err vs linear':>13s}")
    base = None
    for name, s, ls, params in cases(args.res, args.lights, args.area_lights, args.many_lights):
        integ = lightcuts.load_dict({"type": "lightcuts", "stats": True, **params})
        if ls is not None:
            integ.use_lights(s, ls)
        img = np.array(lightcuts.render(s, integrator=integ))  # warm-up: trees, kernels
        times = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            img = np.array(lightcuts.render(s, integrator=integ))
            times.append(time.perf_counter() - t)
        ms = 1000 * statistics.median(times)
        base = base or ms
        err = "skipped"
        if params.get("area_samples", 0) < 1_000_000:
            lin = lightcuts.load_dict({"type": "linear", **{k: v for k, v in params.items()}})
            if ls is not None:
                lin.use_lights(s, ls)
            ref = np.array(lightcuts.render(s, integrator=lin))[..., :3]
            y = lambda a: a[..., :3] @ np.array([0.2127, 0.7152, 0.0722])
            lit = y(ref) > 0.01 * max(y(ref).mean(), 1e-30)
            err = f"{np.mean(np.abs(y(img) - y(ref))[lit] / y(ref)[lit]):.4f}" if lit.any() \
                else "dark"
        st = integ.stats
        print(f"{name:46s} {st['mean_cut_size']:7.1f} {st['max_cut_size']:5d} "
              f"{st['mean_shadow_rays']:8.1f} {ms:8.1f} {ms / base:8.2f} "
              f"{str(bool(np.isfinite(img).all())):>6s} {err:>13s}")


if __name__ == "__main__":
    main()
