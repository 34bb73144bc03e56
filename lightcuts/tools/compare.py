"""Error against run time (issue "Global illumination …, error against run time"; thesis ch. 5).

``lightcuts compare SCENE.xml`` renders one scene with Mitsuba's path tracer at a sweep of
sample counts, ``linear``, ``ward`` at a few thresholds, ``lightcuts`` at thresholds 0.5 %–8 %
(and, where the camera sees emitters, at 2 % with emission samples: the visible lamps' pixel
coverage from cheap camera rays, see lightcuts/integrators/base.py), the unbiased
``stochastic_lightcuts`` (cut size 16) and ``light_tree_path`` (the light-tree path tracer, at
the path tracer's depth) at sweeps of sample counts, and measures each against a high-spp
path-traced reference: wall time (median of ``repeats`` runs after one warm-up run, whose extra
time is reported as compile time), shadow rays, relMSE, mean relative error and FLIP
(``flip-evaluator``). Every run loads a fresh integrator, so a time is the whole frame from a
loaded scene — light set, VPLs and trees included; only the kernels are warm. It writes
``results.csv``, ``results.json``, a log-log plot of error against time and per-pixel images
(lightcuts' cut size and relative error).

The reference (Mitsuba ``path``; ``max_depth`` 2 for direct light, ``vpl_max_depth + 2`` with
VPLs so that both integrate paths of the same length) is cached as an EXR beside the outputs,
with its spp, seconds and the Mitsuba version in a JSON sidecar, and reused when those match.

The scene's own integrator is never used. ``params`` (the CLI's ``-P key=value``) are added
to every many-light configuration, ``plugin.key`` to that plugin's only; ``integrators``
(``--integrator``) picks which of :data:`INTEGRATORS` run besides ``path``;
``sensor`` (``--sensor``) which of the scene's sensors renders.
"""
from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import os
import pathlib
import statistics
import time

import drjit as dr
import mitsuba as mi
import numpy as np

from lightcuts.integrators.base import camera_rays
from lightcuts.plugins import INTEGRATORS, LIGHT_SET_INTEGRATORS
from lightcuts.scene import load_file, load_dict, render

PATH_SPP = (1, 4, 16, 64, 256)
WARD_THRESHOLDS = (0.02, 0.08)
LC_THRESHOLDS = (0.005, 0.01, 0.02, 0.04, 0.08)
#: extra sample counts for lightcuts at 2%: many-light methods have an error floor set by
#: pixel sampling (edges, visible emitters), which more camera samples lower
LC_SPP = (16,)
#: lightcuts at 2% with emission samples, as (spp, emission_spp), run where the camera sees an
#: emitter: on stress/many_lamps.xml (64²) the visible lamps' coverage is 82–94% of lightcuts'
#: relMSE, and 4,096 emission rays a pixel (one launch, ~0.2 s) cost less than one more
#: shading sample (~0.3 s)
LC_EMISSION = ((4, 1024), (16, 4096))
#: stochastic lightcuts' sample counts (cut size 16): unbiased for the light set, its noise
#: falls as 1/spp
SLC_SPP = (1, 4, 16, 64)
#: parameters the sweep sets itself, and the option that sets them instead
SWEPT = {"threshold": "the sweep's thresholds", "area_samples": "--lights",
         "env_samples": "--lights", "vpls": "--vpls",
         "vpl_max_depth": "compare()'s vpl_max_depth, which the reference's depth follows",
         "stats": "always on"}


@dataclasses.dataclass
class Row:
    label: str
    integrator: str
    parameter: str
    seconds: float  # median wall time, warm
    compile_seconds: float
    shadow_rays_per_sample: float | None
    mean_cut_size: float | None
    rel_mse: float
    mean_rel_error: float
    flip: float


def luminance(img):
    return img[..., :3] @ np.array([0.212671, 0.715160, 0.072169])


def rel_mse(img, ref, eps=1e-2):
    return float(np.mean((img[..., :3] - ref[..., :3]) ** 2 / (ref[..., :3] ** 2 + eps)))


def mean_rel_error(img, ref):
    a, b = luminance(img), luminance(ref)
    lit = b > 0.01 * b.mean()
    return float(np.mean(np.abs(a - b)[lit] / b[lit]))


def flip_error(img, ref):
    import flip_evaluator as flip

    peak = float(luminance(ref).max())
    if not peak > 0:
        raise ValueError("FLIP needs a reference with some light in it; it is black")
    # HDR-FLIP brackets its exposures from the reference and aborts the process (a C++
    # terminate) when tiny values collapse the bracket (measured: a uniform 1e-10 image);
    # one factor on both images only moves the bracket.
    scale = 1.0 if peak >= 1e-3 else 1.0 / peak
    _, mean, _ = flip.evaluate(np.ascontiguousarray(ref[..., :3] * scale, np.float32),
                               np.ascontiguousarray(img[..., :3] * scale, np.float32), "HDR",
                               applyMagma=False)
    return float(mean)


def _timed_renders(scene, integrator: dict, spp: int, repeats: int, sensor: int = 0):
    times, img, integ = [], None, None
    for _ in range(repeats + 1):
        integ = load_dict(integrator)
        t = time.perf_counter()
        img = np.array(render(scene, integrator=integ, sensor=sensor, spp=spp))
        times.append(time.perf_counter() - t)
    warm = statistics.median(times[1:])
    return img, integ, warm, max(times[0] - warm, 0.0)


def reference(scene_path: str, scene, defines: dict, out: pathlib.Path, spp: int,
              max_depth: int, sensor: int = 0):
    """The cached path-traced reference (see module doc)."""
    identity = {"scene": os.path.abspath(scene_path), "defines": defines,
                "max_depth": max_depth, "mtime": os.path.getmtime(scene_path)}
    if sensor:  # sensor 0 keeps the key (and the cache) references had before --sensor
        identity["sensor"] = sensor
    key = json.dumps(identity, sort_keys=True)
    name = "reference_" + hashlib.sha1(key.encode()).hexdigest()[:10]
    exr, meta_path = out / f"{name}.exr", out / f"{name}.json"
    if exr.exists() and meta_path.exists():
        meta = json.loads(meta_path.read_text())
        if meta.get("spp") == spp and meta.get("mitsuba") == mi.__version__:
            return np.array(mi.Bitmap(str(exr)), np.float32), meta
    integ = load_dict({"type": "path", "max_depth": max_depth})
    t = time.perf_counter()
    img = np.array(render(scene, integrator=integ, sensor=sensor, spp=spp, seed=12345),
                   np.float32)
    meta = {"spp": spp, "seconds": time.perf_counter() - t, "mitsuba": mi.__version__,
            "max_depth": max_depth, "scene": os.path.abspath(scene_path), "defines": defines,
            "sensor": sensor}
    mi.Bitmap(np.ascontiguousarray(img[..., :3])).write(str(exr))
    meta_path.write_text(json.dumps(meta, indent=2))
    return img[..., :3], meta


def plugin_params(params: dict, integrators) -> dict[str, dict]:
    """``params`` split per plugin: a bare key goes to every light-set plugin in
    ``integrators`` (:data:`LIGHT_SET_INTEGRATORS`), ``plugin.key`` to that one; a key the sweep sets
    itself is refused (see SWEPT)."""
    out = {kind: {} for kind in integrators}
    for name, value in params.items():
        kind, _, key = name.rpartition(".")
        if kind and kind not in INTEGRATORS:
            raise ValueError(f"-P {name}: {kind!r} is not one of {', '.join(INTEGRATORS)}")
        if kind and kind not in integrators:
            raise ValueError(f"-P {name}: {kind} is not compared (integrators: "
                             f"{', '.join(integrators)})")
        if key in SWEPT:
            raise ValueError(f"-P {name}: compare sets '{key}' itself ({SWEPT[key]})")
        # A bare key is a light-set integrator's: light_tree_path takes only its own.
        for k in (kind,) if kind else [i for i in integrators if i in LIGHT_SET_INTEGRATORS]:
            out[k][key] = value
    return out


def configurations(vpls: int, lights: int, vpl_max_depth: int, path_depth: int,
                   path_spp=PATH_SPP, ward_thresholds=WARD_THRESHOLDS,
                   lc_thresholds=LC_THRESHOLDS, lc_spp=LC_SPP, lc_lights=(),
                   lc_emission=LC_EMISSION, slc_spp=SLC_SPP, integrators=INTEGRATORS,
                   params=None):
    common = {"area_samples": lights, "env_samples": lights, "stats": True}
    if vpls:
        common.update(vpls=vpls, vpl_max_depth=vpl_max_depth)
    extra = plugin_params(params or {}, integrators)

    def plugin(kind, **swept):
        return {"type": kind, **swept, **common, **extra[kind]}

    yield "path", "", {"type": "path", "max_depth": path_depth}, path_spp
    if "linear" in integrators:
        yield "linear", "", plugin("linear"), None
    if "ward" in integrators:
        for t in ward_thresholds:
            yield "ward", f"threshold={t}", plugin("ward", threshold=t), None
    if "lightcuts" in integrators:
        for t in lc_thresholds:
            yield "lightcuts", f"threshold={t}", plugin("lightcuts", threshold=t), None
        if lc_spp:
            yield "lightcuts", "threshold=0.02", plugin("lightcuts", threshold=0.02), lc_spp
        for count in lc_lights:  # the discretisation: more point lights, same threshold
            yield "lightcuts", f"threshold=0.02 lights={count}", {
                **plugin("lightcuts", threshold=0.02), "area_samples": count,
                "env_samples": count}, None
        # A -P emission_spp of the user's is every lightcuts row's already.
        if "emission_spp" not in extra["lightcuts"]:
            for s, e in lc_emission:
                yield "lightcuts", f"threshold=0.02 emission_spp={e}", {
                    **plugin("lightcuts", threshold=0.02), "emission_spp": e}, (s,)
    if "stochastic_lightcuts" in integrators:
        slc = plugin("stochastic_lightcuts", cut_size=16)
        yield "stochastic_lightcuts", f"cut_size={slc['cut_size']}", slc, slc_spp
    if "light_tree_path" in integrators:
        yield "light_tree_path", "", {"type": "light_tree_path", "max_depth": path_depth,
                                      **extra["light_tree_path"]}, path_spp


def compare(scene_path: str, out: str, defines: dict | None = None, vpls: int = 0,
            lights: int = 16384, vpl_max_depth: int = 5, ref_spp: int = 4096,
            repeats: int = 3, spp: int = 0, log=print, sensor: int = 0,
            **sweeps) -> list[Row]:
    defines = dict(defines or {})
    scene = load_file(scene_path, **defines)
    if not 0 <= sensor < len(scene.sensors()):
        raise ValueError(f"sensor {sensor} is out of range: the scene has "
                         f"{len(scene.sensors())} sensor(s)")
    spp = spp or scene.sensors()[sensor].sampler().sample_count()
    path_depth = vpl_max_depth + 2 if vpls else 2
    if "lc_emission" not in sweeps and not sees_emitters(scene, sensor):
        sweeps["lc_emission"] = ()
    configs = list(configurations(vpls, lights, vpl_max_depth, path_depth, **sweeps))
    for _, _, integrator, _ in configs:  # a bad parameter fails before the reference renders
        load_dict(integrator)
    out_dir = pathlib.Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    ref, meta = reference(scene_path, scene, defines, out_dir, ref_spp, path_depth, sensor)
    log(f"reference: path max_depth={path_depth}, {meta['spp']} spp, "
        f"{meta['seconds']:.1f} s (mitsuba {meta['mitsuba']})")
    if not luminance(ref).max() > 0:
        raise ValueError(f"the path-traced reference of {scene_path} (sensor {sensor}) is "
                         "black: no light reaches what the sensor sees, nothing to compare")
    rows, images = [], {}
    for kind, param, integrator, spp_sweep in configs:
        for s in (spp_sweep or (spp,)):
            swept = f"{param} spp={s}".strip()
            label = f"{kind} {param if spp_sweep is None else swept}".strip()
            img, integ, sec, compile_s = _timed_renders(scene, integrator, s, repeats, sensor)
            st = getattr(integ, "stats", {}) or {}
            row = Row(label, kind, param if spp_sweep is None else swept, sec, compile_s,
                      st.get("mean_shadow_rays"), st.get("mean_cut_size"), rel_mse(img, ref),
                      mean_rel_error(img, ref), flip_error(img, ref))
            rows.append(row)
            images[label] = img
            log(format_row(row))
    _write(out_dir, rows, images, ref, scene_path)
    return rows


def sees_emitters(scene, sensor: int = 0, rays_per_pixel: int = 4) -> bool:
    """Whether the camera sees some emission directly (an emitting shape or the environment),
    from ``rays_per_pixel`` random camera rays per pixel: the emission-sample rows' condition."""
    sensor = scene.sensors()[sensor]
    size = sensor.film().crop_size()
    sampler = mi.load_dict({"type": "independent", "sample_count": rays_per_pixel})
    n = int(size[0]) * int(size[1]) * rays_per_pixel
    sampler.seed(0, n)
    ray, _, _, _ = camera_rays(sensor, sampler, 0, n // rays_per_pixel, rays_per_pixel)
    si = scene.ray_intersect(ray)
    return bool(dr.any(dr.max(si.emitter(scene).eval(si)) > 0)[0])


def format_row(r: Row) -> str:
    rays = "" if r.shadow_rays_per_sample is None else f"{r.shadow_rays_per_sample:10.1f}"
    return (f"{r.label:34s} {r.seconds:8.3f} s {r.compile_seconds:6.2f} s {rays:>10s} "
            f"{r.rel_mse:10.2e} {r.mean_rel_error:8.4f} {r.flip:7.4f}")


def header() -> str:
    return (f"{'configuration':34s} {'time':>10s} {'compile':>8s} {'rays/spl':>10s} "
            f"{'relMSE':>10s} {'mean rel':>8s} {'FLIP':>7s}")


def _write(out: pathlib.Path, rows, images, ref, scene_path):
    fields = [f.name for f in dataclasses.fields(Row)]
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        for r in rows:
            w.writerow(dataclasses.asdict(r))
    (out / "results.json").write_text(json.dumps(
        {"scene": os.path.abspath(scene_path), "rows": [dataclasses.asdict(r) for r in rows]},
        indent=2))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # plots are a bonus; the tables are the result
        return
    fig, ax = plt.subplots(figsize=(6, 4.5), constrained_layout=True)
    for kind, marker in (("path", "o"), ("light_tree_path", "v"), ("stochastic_lightcuts", "x"),
                         ("linear", "s"), ("ward", "^"), ("lightcuts", "D")):
        pts = [(r.seconds, r.rel_mse, r.parameter) for r in rows if r.integrator == kind]
        if pts:
            ax.loglog([p[0] for p in pts], [p[1] for p in pts], marker=marker, label=kind)
            for x, y, p in pts:
                ax.annotate(p.replace("threshold=", "").replace("spp=", "×"), (x, y),
                            fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.set_xlabel("wall time (s, warm, median)")
    ax.set_ylabel("relMSE against the path-traced reference")
    ax.set_title(pathlib.Path(scene_path).stem)
    ax.legend()
    fig.savefig(out / "error_vs_time.png", dpi=100)
    plt.close(fig)
    lc = images.get("lightcuts threshold=0.02")
    if lc is not None and lc.shape[-1] >= 5:
        fig, axes = plt.subplots(1, 2, figsize=(9, 4), constrained_layout=True)
        im = axes[0].imshow(lc[..., 3], cmap="magma")
        axes[0].set_title("lightcuts 2%: cut size")
        fig.colorbar(im, ax=axes[0], shrink=0.8)
        err = np.abs(luminance(lc) - luminance(ref)) / np.maximum(luminance(ref), 1e-3)
        im = axes[1].imshow(err, cmap="magma", vmin=0, vmax=0.2)
        axes[1].set_title("lightcuts 2%: relative error vs reference")
        fig.colorbar(im, ax=axes[1], shrink=0.8)
        for a in axes:
            a.set_axis_off()
        fig.savefig(out / "lightcuts_cut_and_error.png", dpi=100)
        plt.close(fig)
