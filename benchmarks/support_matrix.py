"""Which Mitsuba plugins each integrator renders, and how close to Mitsuba's `path` it gets.

One small scene per plugin in the style of Mitsuba's documentation (a sphere on a floor under a
rectangle lamp; the plugin under test replaces the sphere's BSDF, the lamp, the sphere, the
sampler, the sensor, or adds a medium), rendered by every integrator of the registry and by
Mitsuba's `path` at full depth with many samples. A cell is the frame mean's relative
difference against `path` (the bias a user would see; the light-set integrators also carry
VPLs' limits: no caustics, clamping) and relMSE, or the one line of a refusal. A row's noise
column is the standard deviation of `path`'s own frame mean at the light-set integrators' 32
spp over ``--noise-seeds`` camera seeds: the camera-sampling noise each 32-spp cell of the row
carries (÷√2 at stochastic lightcuts' 64 spp, ÷√8 at 256). It is large where a delta chain
shows the lamp: a sub-pixel reflection, and glass, whose chains pick reflection or transmission
with probability ~R at weight 1 (thindielectric: ±2.5–2.8%; one seed's linear +4.1%, the next
seven's −1.8…−4.5%; its expectation ≈ −1%, five comparisons at 1,024–2,048 spp reading
0.0…−2.3%). The table is what `docs/support.md` shows; the tests that check each feature
against a reference are named there.

    .venv/bin/python benchmarks/support_matrix.py --noise-seeds 8 --out docs/support_matrix.md
"""
from __future__ import annotations

import argparse
import gc
import pathlib
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
import lightcuts  # noqa: E402  (selects the variant, registers the plugins)
import mitsuba as mi  # noqa: E402
from lightcuts.tools.compare import rel_mse  # noqa: E402
from plugins import INTEGRATORS  # noqa: E402

#: per-integrator settings: small light sets and a few VPLs keep a 16² cell at seconds; enough
#: camera samples that a glossy highlight's pixel noise stays under ~1% of the frame mean
#: (at 4 spp a roughconductor ball's frame read +4.9% from camera sampling alone)
SETTINGS = {
    "linear": dict(spp=32, area_samples=4096, env_samples=4096, vpls=1000),
    "ward": dict(spp=32, area_samples=4096, env_samples=4096, vpls=1000),
    "lightcuts": dict(spp=32, area_samples=4096, env_samples=4096, vpls=1000),
    "stochastic_lightcuts": dict(spp=64, area_samples=4096, env_samples=4096, vpls=1000,
                                 clamp=0.0),
    "light_tree_path": dict(spp=256),
}


def _grey(v):
    return {"type": "rgb", "value": [v, v, v]}


def _env_file(folder: pathlib.Path) -> str:
    """A small sky: blue above, a warm sun-like spot, dark below (written once per run)."""
    h, w = 16, 32
    theta = (np.arange(h) + 0.5) / h * np.pi
    img = np.zeros((h, w, 3), np.float32)
    img[:] = np.where(theta[:, None, None] < np.pi / 2, [0.4, 0.6, 1.0], [0.05, 0.05, 0.05])
    img[3, 5] = [60.0, 50.0, 40.0]
    path = folder / "sky.exr"
    mi.Bitmap(img).write(str(path))
    return str(path)


def _tex_file(folder: pathlib.Path) -> str:
    img = np.zeros((8, 8, 3), np.float32)
    img[(np.arange(8)[:, None] + np.arange(8)) % 2 == 0] = [1.0, 0.8, 0.3]
    path = folder / "checker.exr"
    mi.Bitmap(img).write(str(path))
    return str(path)


def _obj_file(folder: pathlib.Path) -> str:
    """An octahedron (closed, 8 faces)."""
    v = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]
    f = [(1, 3, 5), (3, 2, 5), (2, 4, 5), (4, 1, 5), (3, 1, 6), (2, 3, 6), (4, 2, 6), (1, 4, 6)]
    path = folder / "octa.obj"
    path.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in v)
                    + "".join(f"f {a} {b} {c}\n" for a, b, c in f))
    return str(path)


def base_scene(res: int) -> dict:
    """The scene every case starts from: a sphere on a floor under a rectangle lamp."""
    T = mi.ScalarTransform4f
    return {
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0, 1.2, 3.5], target=[0, 0.4, 0],
                                           up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res,
                            "rfilter": {"type": "box"}, "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": 4}},
        "floor": {"type": "rectangle",
                  "to_world": T().rotate([1, 0, 0], -90).scale(3),
                  "bsdf": {"type": "diffuse", "reflectance": _grey(0.5)}},
        "object": {"type": "sphere", "center": [0, 0.5, 0], "radius": 0.5,
                   "bsdf": {"type": "diffuse", "reflectance": _grey(0.7)}},
        "lamp": {"type": "rectangle",
                 "to_world": T().translate([0.5, 2.5, 0.5]).rotate([1, 0, 0], 90).scale(0.4),
                 "emitter": {"type": "area", "radiance": _grey(10.0)}},
    }


def cases(folder: pathlib.Path) -> dict:
    """{category: {plugin: function(scene dict) -> None (edits it)}}."""
    sky, tex, obj = _env_file(folder), _tex_file(folder), _obj_file(folder)
    T = mi.ScalarTransform4f

    def bsdf(d):
        return lambda s: s["object"].update(bsdf=d)

    rough = {"alpha": 0.2}
    bsdfs = {
        "diffuse": bsdf({"type": "diffuse"}),
        "roughplastic": bsdf({"type": "roughplastic", **rough}),
        "plastic": bsdf({"type": "plastic"}),
        "roughconductor": bsdf({"type": "roughconductor", **rough}),
        "conductor": bsdf({"type": "conductor"}),
        "roughdielectric": bsdf({"type": "roughdielectric", **rough}),
        "dielectric": bsdf({"type": "dielectric"}),
        "thindielectric": bsdf({"type": "thindielectric"}),
        "principled": bsdf({"type": "principled", "roughness": 0.3, "metallic": 0.5}),
        "principledthin": bsdf({"type": "principledthin", "roughness": 0.3}),
        "blendbsdf": bsdf({"type": "blendbsdf", "weight": 0.5,
                           "a": {"type": "diffuse"}, "b": {"type": "roughconductor"}}),
        "twosided": bsdf({"type": "twosided", "b": {"type": "diffuse"}}),
        "mask": bsdf({"type": "mask", "opacity": {"type": "bitmap", "filename": tex},
                      "bsdf": {"type": "diffuse"}}),
        "bumpmap": bsdf({"type": "bumpmap", "arbitrary": {"type": "bitmap", "filename": tex},
                         "bsdf": {"type": "roughplastic"}}),
        "normalmap": bsdf({"type": "normalmap", "normalmap": {"type": "bitmap",
                                                              "filename": tex, "raw": True},
                           "bsdf": {"type": "diffuse"}}),
        "polarizer": bsdf({"type": "polarizer"}),
        "pplastic": bsdf({"type": "pplastic"}),
        "retarder": bsdf({"type": "retarder"}),
        "circular": bsdf({"type": "circular"}),
        "hair": bsdf({"type": "hair"}),
        "null": bsdf({"type": "null"}),
        "phong": bsdf({"type": "phong"}),
        "checkerboard (texture)": bsdf({"type": "diffuse", "reflectance":
                                        {"type": "checkerboard",
                                         "to_uv": T().scale([8, 8, 1])}}),
        "bitmap (texture)": bsdf({"type": "diffuse", "reflectance":
                                  {"type": "bitmap", "filename": tex}}),
    }

    def lamp(d):
        def edit(s):
            del s["lamp"]
            s["light"] = d
        return edit

    emitters = {
        "area": lambda s: None,
        "point": lamp({"type": "point", "position": [0.5, 2.0, 0.5], "intensity": _grey(4.0)}),
        "spot": lamp({"type": "spot", "cutoff_angle": 30, "intensity": _grey(8.0),
                      "to_world": T().look_at(origin=[0.5, 2.0, 0.5], target=[0, 0, 0],
                                              up=[0, 0, 1])}),
        "spot (textured)": lamp({"type": "spot", "cutoff_angle": 30, "intensity": _grey(8.0),
                                 "texture": {"type": "bitmap", "filename": tex},
                                 "to_world": T().look_at(origin=[0.5, 2.0, 0.5],
                                                         target=[0, 0, 0], up=[0, 0, 1])}),
        "projector": lamp({"type": "projector", "fov": 40, "scale": 8.0,
                           "irradiance": {"type": "bitmap", "filename": tex},
                           "to_world": T().look_at(origin=[0.5, 2.0, 0.5], target=[0, 0, 0],
                                                   up=[0, 0, 1])}),
        "directional": lamp({"type": "directional", "direction": [-0.3, -1, -0.2],
                             "irradiance": _grey(2.0)}),
        "constant": lamp({"type": "constant", "radiance": _grey(0.8)}),
        "envmap": lamp({"type": "envmap", "filename": sky}),
        "envmap (rotated, translated)": lamp({"type": "envmap", "filename": sky,
                                              "to_world": T().translate([0.3, 0.2, -0.4])
                                              .rotate([0, 1, 0], 60)}),
        "directionalarea": lambda s: s["lamp"].update(emitter={"type": "directionalarea",
                                                                "radiance": _grey(10.0)}),
    }

    def shape(d):
        return lambda s: s.update(object={**d, "bsdf": {"type": "diffuse"}})

    group = {"type": "shapegroup",
             "s": {"type": "sphere", "radius": 0.3, "bsdf": {"type": "roughconductor"}}}
    shapes = {
        "sphere": lambda s: None,
        "cube": shape({"type": "cube", "to_world": T().translate([0, 0.4, 0]).scale(0.4)}),
        "cylinder": shape({"type": "cylinder", "p0": [0, 0, 0], "p1": [0, 0.8, 0],
                           "radius": 0.3}),
        "disk": shape({"type": "disk", "to_world": T().translate([0, 0.5, 0]).scale(0.5)}),
        "obj": shape({"type": "obj", "filename": obj,
                      "to_world": T().translate([0, 0.5, 0]).scale(0.5)}),
        "instance (shapegroup)": lambda s: (s.pop("object"), s.update(
            group=group,
            i1={"type": "instance", "shapegroup": {"type": "ref", "id": "group"},
                "to_world": T().translate([-0.4, 0.3, 0])},
            i2={"type": "instance", "shapegroup": {"type": "ref", "id": "group"},
                "to_world": T().translate([0.4, 0.3, 0.2])})),
    }
    media = {
        "homogeneous": lambda s: s["object"].update(
            bsdf={"type": "null"},
            interior={"type": "homogeneous", "sigma_t": 2.0, "albedo": 0.8}),
    }

    def sampler(name):
        return lambda s: s["sensor"].update(sampler={"type": name, "sample_count": 4})

    samplers = {n: sampler(n) for n in ("independent", "stratified", "multijitter",
                                         "orthogonal", "ldsampler")}
    sensors = {
        "perspective": lambda s: None,
        "thinlens": lambda s: s["sensor"].update(type="thinlens", aperture_radius=0.05,
                                                 focus_distance=3.5),
        "orthographic": lambda s: s["sensor"].update(
            type="orthographic", to_world=T().look_at(origin=[0, 1.2, 3.5],
                                                      target=[0, 0.4, 0], up=[0, 1, 0])
            .scale([1.5, 1.5, 1])),
    }
    return {"BSDFs and textures": bsdfs, "emitters": emitters, "shapes": shapes,
            "media": media, "samplers": samplers, "sensors": sensors}


def _clean(scene: dict) -> dict:
    sensor = scene["sensor"]
    if sensor["type"] == "orthographic":
        sensor.pop("fov", None)
    return scene


#: the light-set integrators' camera samples, at which a row's noise column measures `path`
NOISE_SPP = SETTINGS["linear"]["spp"]


def _render(scene_dict: dict, integrator: dict, spp: int, seeds=(0,)) -> np.ndarray:
    """The image (the first seed's; with several seeds, one image per seed, stacked)."""
    scene_dict = {**scene_dict, "integrator": integrator}
    scene = lightcuts.load_dict(scene_dict)
    imgs = [np.array(lightcuts.render(scene, spp=spp, seed=k), dtype=np.float64)[..., :3]
            for k in seeds]
    return imgs[0] if len(imgs) == 1 else np.stack(imgs)


def _first_line(e: Exception) -> str:
    text = str(e).strip().splitlines()
    line = next((t for t in text if "Error" in t or "error" in t or "refuse" in t), None)
    line = (text[-1] if line is None else line) if text else type(e).__name__
    return f"{type(e).__name__}: {line.strip()[:140]}".replace("|", "\\|")


def run_case(edit, res: int, ref_spp: int, integrators, reference: str = "path",
             noise_seeds: int = 0) -> dict:
    scene = base_scene(res)
    edit(scene)
    scene = _clean(scene)
    row = {}
    try:
        ref = _render(scene, {"type": reference, "max_depth": 8}, ref_spp)
    except Exception as e:  # noqa: BLE001 — a plugin Mitsuba itself cannot render here
        return {"path": _first_line(e)}
    mean = ref.mean()
    row["path"] = f"mean {mean:.3g}"
    if noise_seeds > 1 and mean > 0:
        # seeds after the reference's 0: independent of it and of the cells' camera samples
        noisy = _render(scene, {"type": reference, "max_depth": 8}, NOISE_SPP,
                        range(1, noise_seeds + 1))
        row["noise"] = f"±{100 * np.std(noisy.mean(axis=(1, 2, 3)) / mean, ddof=1):.1f}%"
    for name in integrators:
        settings = dict(SETTINGS[name])
        spp = settings.pop("spp")
        params = {"type": name, **settings}
        if name == "light_tree_path":
            params["max_depth"] = 8
        start = time.perf_counter()
        try:
            img = _render(scene, params, spp)
        except Exception as e:  # noqa: BLE001 — a refusal is the cell's content
            row[name] = "refused: " + _first_line(e)
            continue
        finally:
            # A failed load's traceback keeps its scene, whose shapes stay registered and are
            # traced by every later kernel's calls (an instance makes them all fail).
            gc.collect()
        seconds = time.perf_counter() - start
        if not np.isfinite(img).all():
            row[name] = "non-finite pixels"
            continue
        diff = (img.mean() - mean) / mean if mean > 0 else float("nan")
        row[name] = f"{100 * diff:+.1f}% (relMSE {rel_mse(img, ref):.2g}, {seconds:.1f} s)"
    return row


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--res", type=int, default=24)
    parser.add_argument("--ref-spp", type=int, default=1024)
    parser.add_argument("--only", default="", help="comma-separated plugin names (default: all)")
    parser.add_argument("--integrators", default=",".join(INTEGRATORS))
    parser.add_argument("--noise-seeds", type=int, default=0,
                        help=f"camera seeds of a noise column (path at {NOISE_SPP} spp; "
                             "0: none; docs/support.md: 8)")
    parser.add_argument("--out", default="", help="write the Markdown table here too")
    args = parser.parse_args(argv)
    only = {s.strip() for s in args.only.split(",") if s.strip()}
    integrators = [s for s in args.integrators.split(",") if s]
    if args.noise_seeds < 0 or args.noise_seeds == 1:
        raise ValueError("support_matrix: --noise-seeds must be 0 (no noise column) or >= 2")
    noise = [f"noise ({NOISE_SPP} spp)"] if args.noise_seeds else []
    lines = []
    with tempfile.TemporaryDirectory() as tmp:
        for category, plugins in cases(pathlib.Path(tmp)).items():
            chosen = {k: v for k, v in plugins.items() if not only or k in only}
            if not chosen:
                continue
            lines += ["", f"### {category}", "",
                      "| plugin | reference | "
                      + " | ".join(noise + [f"`{n}`" for n in integrators]) + " |",
                      "|---|---|" + "---|" * (len(noise) + len(integrators))]
            for plugin, edit in chosen.items():
                # Mitsuba's `path` ignores media; `volpath` is the reference there
                reference = "volpath" if category == "media" else "path"
                row = run_case(edit, args.res, args.ref_spp, integrators, reference,
                               args.noise_seeds)
                cells = [row.get("path", "")] + [row.get("noise", "–") for _ in noise] + \
                    [row.get(n, "–") for n in integrators]
                lines.append(f"| `{plugin}` | " + " | ".join(cells) + " |")
                print(lines[-1], flush=True)
    text = "\n".join(lines) + "\n"
    if args.out:
        pathlib.Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
