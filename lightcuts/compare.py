"""Error against run time (issue "Global illumination …, error against run time"; thesis ch. 5).

``lightcuts compare SCENE.xml`` renders one scene with Mitsuba's path tracer at a sweep of
sample counts, ``linear``, ``ward`` at a few thresholds and ``lightcuts`` at thresholds
0.5 %–8 %, and measures each against a high-spp path-traced reference: wall time (median of
``repeats`` runs after one warm-up run, whose extra time is reported as compile time), shadow
rays, relMSE, mean relative error and FLIP (``flip-evaluator``). Every run loads a fresh
integrator, so a time is the whole frame from a loaded scene — light set, VPLs and trees
included; only the kernels are warm. It writes ``results.csv``,
``results.json``, a log-log plot of error against time and per-pixel images (lightcuts' cut
size and relative error).

The reference (Mitsuba ``path``; ``max_depth`` 2 for direct light, ``vpl_max_depth + 2`` with
VPLs so that both integrate paths of the same length) is cached as an EXR beside the outputs,
with its spp, seconds and the Mitsuba version in a JSON sidecar, and reused when those match.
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

import mitsuba as mi
import numpy as np

from .scene import load_file, load_dict, render

PATH_SPP = (1, 4, 16, 64, 256)
WARD_THRESHOLDS = (0.02, 0.08)
LC_THRESHOLDS = (0.005, 0.01, 0.02, 0.04, 0.08)
#: extra sample counts for lightcuts at 2%: many-light methods have an error floor set by
#: pixel sampling (edges, visible emitters), which more camera samples lower
LC_SPP = (16,)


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

    _, mean, _ = flip.evaluate(np.ascontiguousarray(ref[..., :3], np.float32),
                               np.ascontiguousarray(img[..., :3], np.float32), "HDR",
                               applyMagma=False)
    return float(mean)


def _timed_renders(scene, integrator: dict, spp: int, repeats: int):
    times, img, integ = [], None, None
    for _ in range(repeats + 1):
        integ = load_dict(integrator)
        t = time.perf_counter()
        img = np.array(render(scene, integrator=integ, spp=spp))
        times.append(time.perf_counter() - t)
    warm = statistics.median(times[1:])
    return img, integ, warm, max(times[0] - warm, 0.0)


def reference(scene_path: str, scene, defines: dict, out: pathlib.Path, spp: int,
              max_depth: int):
    """The cached path-traced reference (see module doc)."""
    key = json.dumps({"scene": os.path.abspath(scene_path), "defines": defines,
                      "max_depth": max_depth, "mtime": os.path.getmtime(scene_path)},
                     sort_keys=True)
    name = "reference_" + hashlib.sha1(key.encode()).hexdigest()[:10]
    exr, meta_path = out / f"{name}.exr", out / f"{name}.json"
    if exr.exists() and meta_path.exists():
        meta = json.loads(meta_path.read_text())
        if meta.get("spp") == spp and meta.get("mitsuba") == mi.__version__:
            return np.array(mi.Bitmap(str(exr)), np.float32), meta
    integ = load_dict({"type": "path", "max_depth": max_depth})
    t = time.perf_counter()
    img = np.array(render(scene, integrator=integ, spp=spp, seed=12345), np.float32)
    meta = {"spp": spp, "seconds": time.perf_counter() - t, "mitsuba": mi.__version__,
            "max_depth": max_depth, "scene": os.path.abspath(scene_path), "defines": defines}
    mi.Bitmap(np.ascontiguousarray(img[..., :3])).write(str(exr))
    meta_path.write_text(json.dumps(meta, indent=2))
    return img[..., :3], meta


def configurations(vpls: int, lights: int, vpl_max_depth: int, path_depth: int,
                   path_spp=PATH_SPP, ward_thresholds=WARD_THRESHOLDS,
                   lc_thresholds=LC_THRESHOLDS, lc_spp=LC_SPP, lc_lights=()):
    common = {"area_samples": lights, "env_samples": lights}
    if vpls:
        common.update(vpls=vpls, vpl_max_depth=vpl_max_depth)
    yield "path", f"spp={path_spp[0]}", {"type": "path", "max_depth": path_depth}, path_spp
    yield "linear", "", {"type": "linear", "stats": True, **common}, None
    for t in ward_thresholds:
        yield "ward", f"threshold={t}", {"type": "ward", "threshold": t, "stats": True,
                                         **common}, None
    for t in lc_thresholds:
        yield "lightcuts", f"threshold={t}", {"type": "lightcuts", "threshold": t,
                                              "stats": True, **common}, None
    if lc_spp:
        yield "lightcuts", "threshold=0.02", {"type": "lightcuts", "threshold": 0.02,
                                              "stats": True, **common}, lc_spp
    for count in lc_lights:  # the discretisation: more point lights, same threshold
        yield "lightcuts", f"threshold=0.02 lights={count}", {
            "type": "lightcuts", "threshold": 0.02, "stats": True,
            **{**common, "area_samples": count, "env_samples": count}}, None


def compare(scene_path: str, out: str, defines: dict | None = None, vpls: int = 0,
            lights: int = 16384, vpl_max_depth: int = 5, ref_spp: int = 4096,
            repeats: int = 3, spp: int = 0, log=print, **sweeps) -> list[Row]:
    defines = dict(defines or {})
    out_dir = pathlib.Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    scene = load_file(scene_path, **defines)
    spp = spp or scene.sensors()[0].sampler().sample_count()
    path_depth = vpl_max_depth + 2 if vpls else 2
    ref, meta = reference(scene_path, scene, defines, out_dir, ref_spp, path_depth)
    log(f"reference: path max_depth={path_depth}, {meta['spp']} spp, "
        f"{meta['seconds']:.1f} s (mitsuba {meta['mitsuba']})")
    rows, images = [], {}
    for kind, param, integrator, spp_sweep in configurations(vpls, lights, vpl_max_depth,
                                                            path_depth, **sweeps):
        for s in (spp_sweep or (spp,)):
            swept = f"spp={s}" if kind == "path" else f"{param} spp={s}"
            label = f"{kind} {param if spp_sweep is None else swept}".strip()
            img, integ, sec, compile_s = _timed_renders(scene, integrator, s, repeats)
            st = getattr(integ, "stats", {}) or {}
            row = Row(label, kind, param if spp_sweep is None else swept, sec, compile_s,
                      st.get("mean_shadow_rays"), st.get("mean_cut_size"), rel_mse(img, ref),
                      mean_rel_error(img, ref), flip_error(img, ref))
            rows.append(row)
            images[label] = img
            log(format_row(row))
    _write(out_dir, rows, images, ref, scene_path)
    return rows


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
    for kind, marker in (("path", "o"), ("linear", "s"), ("ward", "^"), ("lightcuts", "D")):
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
