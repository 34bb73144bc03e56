"""What each part of the crowd pipeline buys (issue: the crowd framework). Prints tables:

- ``flicker``: stable VPLs (candidates + brightest representative) against per-frame random
  VPLs + random representative: mean |ΔL_indirect| between consecutive frames on pixels of
  static geometry, relative to their mean; and the bias of each against a run with many more
  VPLs (per-frame random, averaged over the frames);
- ``error_flicker``: the issue's flicker of the error: e_t = frame − a converged ``path``
  reference of that frame (every reference with one seed, so that their own change stays
  small; ``--ref-cache`` keeps them), mean |e_t − e_{t−1}| over the pixels that no agent covers
  in either frame, relative to the references' mean there, and the share of it within one
  pixel of an agent; on the built-in box and the README example's scene (``--scenes``), for
  the direct pass's samples per pixel, the indirect thresholds, per-frame random VPLs, and
  the light set and cut around the defaults (light paths, clamp, candidates, ``max_cut``);
  the references' own part (two seeds) is the floor the metric can resolve; ``--ef-split``
  adds where it sits: each layer against its part of the reference (direct light: ``path``
  with max_depth 2) and the frame's by distance to the nearest agent pixel;
- ``map``: the feeler-ray threshold map against a uniform 2% on the indirect pass: shadow rays
  and seconds per frame, error (FLIP, mean relative) against a reference frame (many VPLs,
  threshold 0.5%, many spp);
- ``accuracy``: each frame's direct + indirect against ``linear`` with the same lights and VPLs:
  share of lit pixels within 2·threshold, mean and 99th-percentile relative error; and the
  mean bias of the frame and of its indirect layer against Mitsuba's ``path`` (max_depth =
  the VPL bounces + 2), a reference that shares neither the light set nor the attenuation;
- ``geometry``: seconds per frame to move N agents: one mesh's vertex positions against one
  instance per agent (``to_world`` of each), both through ``mi.traverse``;
- ``scale``: seconds per stage and peak memory per frame for several crowd sizes;
- ``thesis_scale``: one row at the thesis' scale: 1,000 agents of a 10k-triangle capsule,
  50k area-light points, ``--vpls`` light paths, 512², threshold 2%: seconds, peak memory,
  cut size and shadow rays per pixel of frame 0 (kernels compiled) and frame 1;
- ``parallel``: wall seconds of a whole animation (crowd.animate: scene load, frames, files,
  video) serial against a local Dask cluster of 2 and of one-per-core worker processes,
  alternating, median of ``--repeats`` (what the default worker count is chosen from).

    python benchmarks/crowd_pipeline.py --sections flicker,map,accuracy,geometry,scale --res 128

``--config KEY=VALUE`` (repeatable) sets a field of the base config, e.g. ``--config
direct_spp=64 --config clamp=0.005``.
"""
from __future__ import annotations

import argparse
import dataclasses
import resource
import time

import lightcuts  # noqa: F401  (LLVM and the variant first)
import drjit as dr
import mitsuba as mi
import numpy as np

from crowd.config import LOW_FLICKER, CrowdConfig
from crowd.frame import FrameRenderer, indirect_integrator, pixel_seed
from crowd.threshold import primary_hits
from lightcuts.tools.compare import flip_error
from lightcuts.scene import load_dict


def static_mask(r: FrameRenderer, frame: int) -> np.ndarray:
    """Pixels whose primary hit is static geometry at ``frame``."""
    r.crowd.pose(*r.pose(frame))
    si, shape = primary_hits(r.scene, r.scene.sensors()[0])
    m = si.is_valid() & (si.shape != mi.ShapePtr(r.crowd.agents_shape))
    return np.array(m).reshape(shape)


def linear_indirect(r: FrameRenderer):
    """The exact sum over the frame's VPLs, with the indirect pass's clamping and attenuations."""
    return indirect_integrator(r.config, "linear")


def indirect_frames(config: CrowdConfig, frames: int, exact: bool = False):
    """Per frame: the indirect layer, the static-geometry mask, the mask of static pixels with
    no agent within the feelers' reach, the frame's statistics; with ``exact`` a second list,
    the same with the indirect light of ``linear`` over the same VPLs."""
    r = FrameRenderer(config)
    linear = linear_indirect(r) if exact else None
    out, out_exact = [], []
    for f in range(frames):
        res = r.render(f)
        static = static_mask(r, f)
        away = static & (r.threshold_map(f).depth == 0) if config.threshold_map else static
        out.append((res.layers["indirect"], static, away, res.stats))
        if exact:
            ind, _ = r.render_indirect(r.vpls(f), None, pixel_seed(config.seed), linear)
            out_exact.append((ind, static, away, res.stats))
    return (out, out_exact) if exact else out


def flicker(frames, away: bool = False) -> float:
    diffs, means = [], []
    for a_, b_ in zip(frames, frames[1:]):
        (a, ma, aa, _), (b, mb, ab, _) = a_, b_
        m = (aa & ab) if away else (ma & mb)
        la, lb = mi_lum(a)[m], mi_lum(b)[m]
        diffs.append(np.abs(la - lb).mean())
        means.append(0.5 * (la.mean() + lb.mean()))
    return float(np.mean(diffs) / np.mean(means))


def mi_lum(img):
    return img[..., 0] * 0.2126 + img[..., 1] * 0.7152 + img[..., 2] * 0.0722


def section_flicker(base: CrowdConfig, frames: int):
    print(f"\n## flicker ({base.agents} agents, {base.width}², {frames} frames, "
          f"{base.vpls} light paths)")
    stable, stable_exact = indirect_frames(dataclasses.replace(base, stable=True), frames, True)
    random, random_exact = indirect_frames(dataclasses.replace(base, stable=False), frames, True)
    # A uniform 0.5% through the map (t_min = t_max), so that its depth term still marks the
    # pixels away from the agents.
    many = indirect_frames(dataclasses.replace(base, stable=False, vpls=base.vpls * 8,
                                               t_min=0.005, t_max=0.005), frames)
    print("| VPLs | flicker, static pixels | flicker, static away from agents | "
          "mean indirect vs 8× VPLs | VPLs static / dynamic |")
    print("|---|---:|---:|---:|---:|")
    for name, run in (("stable (candidates + brightest)", stable),
                      ("per-frame random + random rep.", random),
                      ("per-frame random, 8× VPLs, 0.5%", many)):
        bias = np.mean([mi_lum(a)[m].mean() / mi_lum(b)[m].mean() - 1
                        for (a, m, _, _), (b, _, _, _) in zip(run, many)])
        s = run[-1][3]
        print(f"| {name} | {flicker(run):.4f} | {flicker(run, True):.4f} | {bias:+.2%} | "
              f"{s['vpls_static']:,} / {s['vpls_dynamic']:,} |")
    for name, run in (("stable, exact sum (linear) over its VPLs", stable_exact),
                      ("per-frame random, exact sum (linear) over its VPLs", random_exact)):
        print(f"| {name} | {flicker(run):.4f} | {flicker(run, True):.4f} | – | – |")
    for label, (s, r_) in (("lightcuts", (stable, random)),
                           ("exact sum", (stable_exact, random_exact))):
        for away in (False, True):
            print(f"flicker random/stable, {label} "
                  f"({'away from agents' if away else 'static pixels'}): "
                  f"{flicker(r_, away) / max(flicker(s, away), 1e-12):.1f}×")


#: the crowd's defaults that the error_flicker rows vary (spelled out: rows keep their meaning
#: when a default changes; the light paths are ``--vpls``'s)
_NOW = dict(direct_spp=16, t_min=0.01, t_max=0.04, clamp=0.01, candidates=4, max_cut=1000)
#: the error_flicker section's rows: a name and the config's changes from the defaults
ERROR_FLICKER_ROWS = (
    ("1 spp + MLAA, indirect 2–8% (the defaults before)",
     dict(direct_spp=1, t_min=0.02, t_max=0.08)),
    ("per-frame random VPLs (1 spp + MLAA, 2–8%)",
     dict(direct_spp=1, t_min=0.02, t_max=0.08, stable=False)),
    ("direct 16 spp, indirect 2–8%", dict(direct_spp=16, t_min=0.02, t_max=0.08)),
    ("direct 16 spp, indirect 1–4%", dict(direct_spp=16, t_min=0.01, t_max=0.04)),
    ("direct 64 spp, indirect 1–4%", dict(direct_spp=64, t_min=0.01, t_max=0.04)),
    # multidimensional lightcuts in the direct pass: a pixel's points share one cut
    ("direct 16 gather points (1 spp), indirect 1–4%",
     dict(direct_spp=1, gather_points=16, t_min=0.01, t_max=0.04)),
    ("direct 4 spp × 4 gather points, indirect 1–4%",
     dict(direct_spp=4, gather_points=4, t_min=0.01, t_max=0.04)),
    ("direct 64 spp, indirect 0.5–2%, max_cut 4000",
     dict(direct_spp=64, t_min=0.005, t_max=0.02, max_cut=4000)),
    # the light set and the indirect cut around the defaults (direct 16 spp, indirect 1–4%)
    ("direct 16 spp, indirect 0.5–2%, max_cut 4000",
     dict(direct_spp=16, t_min=0.005, t_max=0.02, max_cut=4000)),
    ("defaults, VPL clamp 0.05", dict(_NOW, clamp=0.05)),
    ("defaults, 16 candidates per face group", dict(_NOW, candidates=16)),
    ("defaults, 16,000 light paths", dict(_NOW, vpls=16000)),
    ("defaults, 16,000 light paths, clamp 0.005", dict(_NOW, vpls=16000, clamp=0.005)),
    ("defaults, 16,000 light paths, clamp 0.005, max_cut 2000",
     dict(_NOW, vpls=16000, clamp=0.005, max_cut=2000)),
    ("defaults, 16,000 light paths, clamp 0.005, max_cut 4000",
     dict(_NOW, vpls=16000, clamp=0.005, max_cut=4000)),
    ("direct 64 spp, 16,000 light paths, clamp 0.005, max_cut 4000 (`--low-flicker`)",
     dict(_NOW, **LOW_FLICKER)),
    ("direct 16 spp × 4 gather points, 16,000 light paths, clamp 0.005, max_cut 4000",
     dict(_NOW, gather_points=4, vpls=16000, clamp=0.005, max_cut=4000)),
)


def third_party_scene(folder: str, base: CrowdConfig) -> CrowdConfig:
    """The README example's scene as downloaded (a z-up Cornell box, no ids, two boxes; its
    light standing still) with its z-up capsule agents, written into ``folder``."""
    import os

    from crowd_figure import EXAMPLE_XML

    with open(os.path.join(folder, "cbox.xml"), "w") as f:
        f.write(EXAMPLE_XML)
    capsule_ply(os.path.join(folder, "capsule.ply"), 12, 24, z_up=True)
    return dataclasses.replace(base, scene=os.path.join(folder, "cbox.xml"), agents=40,
                               agent_mesh=os.path.join(folder, "capsule.ply"), agent_up="z")


def path_reference(r: FrameRenderer, frame: int, spp: int, seed: int, cache: str | None,
                   label: str, max_depth: int | None = None) -> np.ndarray:
    """Mitsuba's ``path`` (max_depth: default the VPL bounces + 2; 2 is direct light alone)
    of ``frame`` as posed, through the camera with an independent sampler; kept in ``cache``
    (a folder) between runs."""
    import os

    c = r.config
    max_depth = max_depth or c.vpl_max_depth + 2
    name = (f"{label}_{c.width}x{c.height}_a{c.agents}_s{c.seed}_f{frame}_spp{spp}_"
            f"seed{seed}_d{max_depth}.npy")
    path = os.path.join(cache, name) if cache else None
    if path and os.path.exists(path):
        return np.load(path)
    r.crowd.pose(*r.pose(frame))
    r.crowd.set_camera(frame)
    img = np.array(mi.render(r.scene, sensor=r.crowd.reference_sensor(), spp=spp, seed=seed,
                             integrator=load_dict({"type": "path", "max_depth": max_depth})),
                   np.float32)[..., :3]
    if path:
        os.makedirs(cache, exist_ok=True)
        np.save(path, img)
    return img


#: the split's distance classes: static pixels within 1, 2, 4, 8 px of an agent pixel, farther
DISTANCE_CLASSES = (1, 2, 4, 8)


def agent_distance(masks: list, t: int) -> np.ndarray:
    """Per static pixel of frames t − 1 and t: the index in DISTANCE_CLASSES of the first
    (8-neighbourhood) dilation of the agent pixels of either frame that reaches it,
    len(DISTANCE_CLASSES) beyond them all."""
    agent = ~masks[t] | ~masks[t - 1]
    h, w = agent.shape
    out = np.full(agent.shape, len(DISTANCE_CLASSES))
    grown = agent
    for step in range(1, DISTANCE_CLASSES[-1] + 1):
        p = np.pad(grown, 1)
        grown = np.zeros_like(agent)
        for dy in range(3):
            for dx in range(3):
                grown |= p[dy:dy + h, dx:dx + w]
        if step in DISTANCE_CLASSES:
            out[grown & (out == len(DISTANCE_CLASSES))] = DISTANCE_CLASSES.index(step)
    return out


def near_agents(masks: list, t: int) -> np.ndarray:
    """Static pixels of frames t − 1 and t within one pixel (8-neighbourhood) of a pixel
    that an agent covers in either."""
    return (agent_distance(masks, t) == 0) & masks[t] & masks[t - 1]


def error_flicker(ys, refs, masks, where=None, of=None) -> float:
    """mean |e_t − e_{t−1}| (e = frame − its reference, luminance) over the pixels no agent
    covers in either frame, relative to the mean there of the references ``of`` (default
    ``refs``: a layer's part is then given as a share of the whole frame); ``where(t)``: the
    share of it from those of these pixels that ``where`` selects (the sum stays over all)."""
    d, m = [], []
    for t in range(1, len(ys)):
        both = masks[t] & masks[t - 1]
        de = np.abs((ys[t] - refs[t]) - (ys[t - 1] - refs[t - 1]))
        d.append((de * where(t)).sum() / both.sum() if where else de[both].mean())
        m.append((of or refs)[t][both].mean())
    return float(np.mean(d) / np.mean(m))


def section_error_flicker(base: CrowdConfig, frames: int, path_spp: int, scenes, cache,
                          rows=ERROR_FLICKER_ROWS, split: bool = False):
    import tempfile

    for label in scenes:
        with tempfile.TemporaryDirectory() as folder:
            scene_base = base if label == "box" else third_party_scene(folder, base)
            _error_flicker_table(label, scene_base, frames, path_spp, cache, rows, split)


def _error_flicker_table(label, base, frames, path_spp, cache, rows, split):
    import os

    r = FrameRenderer(base)
    rgb_refs = [path_reference(r, f, path_spp, 1, cache, label) for f in range(frames)]
    refs = [mi_lum(x) for x in rgb_refs]
    masks = [static_mask(r, f) for f in range(frames)]
    # the references' own part: two seeds' frame-to-frame changes (frames 0 and 1)
    other = [mi_lum(path_reference(r, f, path_spp, 2, cache, label)) for f in range(2)]
    noise = error_flicker(other, refs[:2], masks[:2]) / np.sqrt(2)
    # the split: each layer against its part of the reference (path with max_depth 2: direct
    # light; the same seed, so that the difference, indirect light, shares its paths)
    direct_refs = [mi_lum(path_reference(r, f, path_spp, 1, cache, label, 2))
                   for f in range(frames)] if split else None
    split_rows = []
    print(f"\n## error flicker against per-frame path references ({label}: {base.agents} "
          f"agents, {base.width}², {frames} frames, path {path_spp} spp, load "
          f"{os.getloadavg()[0]:.1f})")
    print("| run | error flicker | of it within 1 px of an agent | mean bias of the frame vs "
          "path | FLIP vs path | CPU s / frame | direct pass CPU s | shadow rays/px |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for name, change in rows:
        r = FrameRenderer(dataclasses.replace(base, **change))
        r.render(0)  # kernels compiled
        t = time.process_time()
        out = [r.render(f) for f in range(frames)]
        cpu = (time.process_time() - t) / frames
        # the direct pass alone, again (its share of a frame's CPU time)
        t = time.process_time()
        r._render(r.direct, pixel_seed(r.config.seed), r.config.direct_spp)
        direct_cpu = time.process_time() - t
        ys = [mi_lum(o.rgb) for o in out]
        ef = error_flicker(ys, refs, masks)
        ring = error_flicker(ys, refs, masks, lambda t: near_agents(masks, t))
        b = np.mean([y.mean() / ref.mean() - 1 for y, ref in zip(ys, refs)])
        flip = np.mean([flip_error(o.rgb, ref) for o, ref in zip(out, rgb_refs)])
        rays = np.mean([o.stats["shadow_rays_per_pixel"] for o in out])
        print(f"| {name} | {ef:.3%} | {ring / ef:.0%} | {b:+.2%} | {flip:.4f} | {cpu:.2f} | "
              f"{direct_cpu:.2f} | {rays:.0f} |", flush=True)
        if split:
            layer = lambda key: [mi_lum(o.layers[key]) for o in out]
            by_class = [error_flicker(ys, refs, masks, lambda t, k=k: (agent_distance(
                masks, t) == k) & masks[t] & masks[t - 1]) for k in range(len(
                    DISTANCE_CLASSES) + 1)]
            split_rows.append((name, error_flicker(layer("direct"), direct_refs, masks,
                                                   of=refs),
                               error_flicker(layer("indirect"), [a - d for a, d in zip(
                                   refs, direct_refs)], masks, of=refs), by_class))
    print(f"references' own part (|Δ seed 1 − Δ seed 2|/√2, frames 0–1): {noise:.3%}")
    if split:
        print("\nwhere it sits (% of the frame's mean, as above): each layer against its part "
              "of the reference; the frame's by distance to the nearest agent pixel")
        print("| run | direct layer | indirect layer | 1 px | 2 px | 3–4 px | 5–8 px | > 8 px |")
        print("|---|---:|---:|---:|---:|---:|---:|---:|")
        for name, d, i, by_class in split_rows:
            print(f"| {name} | {d:.3%} | {i:.3%} | " + " | ".join(f"{v:.3%}" for v in by_class)
                  + " |")


def section_map(base: CrowdConfig, frames: int):
    print(f"\n## threshold map ({base.agents} agents, {base.width}², {frames} frames)")
    ref_cfg = dataclasses.replace(base, vpls=base.vpls * 4, threshold_map=False,
                                  threshold=0.005, spp=max(base.spp * 16, 16), mlaa=False)
    ref = FrameRenderer(ref_cfg)
    rows = {}
    for name, cfg in (("map t_min–t_max", dataclasses.replace(base, threshold_map=True)),
                      ("uniform 2%", dataclasses.replace(base, threshold_map=False,
                                                         threshold=0.02))):
        r = FrameRenderer(cfg)
        r.render(0)  # compile
        acc = []
        for f in range(frames):
            res = r.render(f)
            sec = res.stats["indirect"]
            truth = ref.render(f).rgb
            acc.append((res.layers["shadow_rays"].mean(), sec, flip_error(res.rgb, truth),
                        rel_err(res.rgb, truth)))
        rows[name] = np.median(np.array(acc), axis=0)
    print("| indirect thresholds | shadow rays/px (both passes) | indirect s | FLIP vs ref | "
          "mean rel. err. |")
    print("|---|---:|---:|---:|---:|")
    for name, (rays, sec, fl, err) in rows.items():
        print(f"| {name} | {rays:.1f} | {sec:.3f} | {fl:.4f} | {err:.4f} |")


def rel_err(img, ref):
    y, yr = mi_lum(img), mi_lum(ref)
    lit = yr > 1e-3 * yr.max()
    return float(np.mean(np.abs(y[lit] - yr[lit]) / yr[lit]))


def within(img, truth, thresholds):
    """Lit pixels' relative errors (luminance) and each one's threshold."""
    y, yt = mi_lum(img), mi_lum(truth)
    lit = yt > 1e-3 * yt.max()
    return np.abs(y[lit] - yt[lit]) / yt[lit], thresholds[lit]


def path_image(scene, max_depth: int, spp: int) -> np.ndarray:
    """Mitsuba's path tracer on the posed scene (one seed for every depth: the difference of
    two depths, the indirect light, has less noise than either)."""
    integrator = load_dict({"type": "path", "max_depth": max_depth})
    return np.array(mi.render(scene, integrator=integrator, spp=spp, seed=1))[..., :3]


def bias(img, ref) -> float:
    return float(mi_lum(img).mean() / mi_lum(ref).mean() - 1)


def section_accuracy(base: CrowdConfig, frames: int, path_spp: int):
    import os

    print(f"\n## accuracy against linear, same lights and VPLs ({base.agents} agents, "
          f"{base.width}², indirect criterion {base.criterion!r}, direct {base.direct_spp} spp"
          f" × {base.gather_points} gather points, {base.vpls} light paths, clamp "
          f"{base.clamp}, max_cut {base.max_cut}, load {os.getloadavg()[0]:.1f})")
    cfg = dataclasses.replace(base, mlaa=False)
    r = FrameRenderer(cfg)
    linear = linear_indirect(r)
    direct_linear = load_dict({"type": "linear", "stats": True, "progress": False})
    direct_linear.use_lights(r.scene, r.direct_lights)
    print("| frame | lit px within 2·t | mean rel. err. | p99 | indirect alone: within 2·t, "
          "mean | LC rays/px | linear rays/px | bias vs path: frame, indirect |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    for f in range(frames):
        res = r.render(f)
        seed = pixel_seed(cfg.seed)
        vpls = r.vpls(f)
        ind, ind_stats = r.render_indirect(vpls, None, seed, integrator=linear)
        # at the direct pass's samples (its gather points as samples of their own), so that a
        # pixel's reference integrates the same footprint (at 1 spp its edges would count)
        dl, dl_stats = r._render(direct_linear, seed, cfg.direct_spp * cfg.gather_points)
        full, direct = (path_image(r.scene, depth, path_spp) for depth in
                        (cfg.vpl_max_depth + 2, 2))
        # The direct pass refines to `threshold`, the indirect one to the map: a pixel's
        # allowance is the larger of the two (each part within its own).
        err, t = within(res.layers["direct"] + res.layers["indirect"], dl + ind,
                        np.maximum(res.layers["threshold"], cfg.threshold))
        err_i, t_i = within(res.layers["indirect"], ind, res.layers["threshold"])
        print(f"| {f} | {np.mean(err <= 2 * t):.2%} | {err.mean():.4f} | "
              f"{np.percentile(err, 99):.4f} | {np.mean(err_i <= 2 * t_i):.1%}, "
              f"{err_i.mean():.4f} | {res.layers['shadow_rays'].mean():.1f} | "
              f"{(ind_stats['shadow_rays'] + dl_stats['shadow_rays']).mean():.0f} | "
              f"{bias(res.rgb, full):+.1%}, {bias(res.layers['indirect'], full - direct):+.1%} |")


def section_geometry(agents_list, repeats: int):
    print("\n## moving the agents through mi.traverse (seconds per frame, median)")
    print("| agents | one mesh: vertex_positions | one instance per agent: to_world |")
    print("|---:|---:|---:|")
    for n in agents_list:
        r = FrameRenderer(CrowdConfig(agents=n, width=16, height=16, frames=repeats + 1,
                                      vpls=0, area_samples=64, threshold_map=False,
                                      mlaa=False))
        mesh_t = []
        for f in range(repeats):
            t = time.perf_counter()
            r.crowd.pose(*r.pose(f + 1))
            dr.eval()
            mesh_t.append(time.perf_counter() - t)
        inst_t = instances_timing(r, n, repeats)
        print(f"| {n:,} | {np.median(mesh_t) * 1e3:.1f} ms | {np.median(inst_t) * 1e3:.1f} ms |")


def instances_timing(r: FrameRenderer, n: int, repeats: int):
    v, f = r.crowd.agent.vertices.astype(np.float32), r.crowd.agent.faces.astype(np.uint32)
    mesh = mi.Mesh("agent", len(v), len(f))
    p = mi.traverse(mesh)
    p["vertex_positions"] = mi.Float(v.ravel())
    p["faces"] = mi.UInt32(f.ravel())
    p.update()
    scene = {"type": "scene", "group": {"type": "shapegroup", "agent": mesh}}
    for i in range(n):
        scene[f"a{i}"] = {"type": "instance", "shape": {"type": "ref", "id": "group"}}
    s = mi.load_dict(scene, parallel=False)
    params = mi.traverse(s)
    out = []
    for k in range(repeats):
        pos, heading, _, _ = r.pose(k + 1)
        t = time.perf_counter()
        for i in range(n):
            params[f"a{i}.to_world"] = mi.ScalarTransform4f().translate(
                [pos[i, 0], r.crowd.region.y, pos[i, 1]]).rotate([0, 1, 0],
                                                                 np.degrees(heading[i]))
        params.update()
        dr.eval()
        out.append(time.perf_counter() - t)
    return out


def section_scale(agents_list, res: int, frames: int, vpls: int):
    print(f"\n## scale ({res}², seconds per frame, median of {frames} after a warm-up)")
    print("| agents | total s | geometry | direct | vpls | map | indirect | mlaa | "
          "VPLs static / dynamic | rays/px | peak RSS MB |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for n in agents_list:
        r = FrameRenderer(CrowdConfig(agents=n, width=res, height=res, frames=frames + 1,
                                      vpls=vpls))
        r.render(0)
        st = [r.render(f + 1).stats for f in range(frames)]
        med = {k: float(np.median([s[k] for s in st])) for k in st[0]}
        stages = ("geometry", "direct", "vpls", "map", "indirect", "mlaa")
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"| {n:,} | {sum(med[k] for k in stages):.2f} | " +
              " | ".join(f"{med[k]:.3f}" for k in stages) +
              f" | {int(med['vpls_static']):,} / {int(med['vpls_dynamic']):,} | "
              f"{med['shadow_rays_per_pixel']:.0f} | {rss:.0f} |")


def capsule_ply(path: str, rings: int = 50, segments: int = 100, z_up: bool = False) -> int:
    """Writes a capsule (a sphere stretched to 2.5 radii tall) of 2·(rings − 1)·segments
    triangles as ASCII PLY, y-up (or z-up); returns the triangle count."""
    theta = np.pi * np.arange(1, rings) / rings
    phi = 2 * np.pi * np.arange(segments) / segments
    y = np.cos(theta)[:, None]
    ring = np.stack([np.sin(theta)[:, None] * np.cos(phi), np.broadcast_to(y, (rings - 1,
                     segments)) * 0.75 + np.sign(y) * 0.5, np.sin(theta)[:, None] * np.sin(phi)],
                    -1).reshape(-1, 3)
    v = np.vstack([[0, 1.25, 0], ring, [0, -1.25, 0]])
    idx = lambda r, s: 1 + r * segments + s % segments
    faces = [(0, idx(0, s + 1), idx(0, s)) for s in range(segments)]
    for r in range(rings - 2):
        for s in range(segments):
            a, b, c, d = idx(r, s), idx(r, s + 1), idx(r + 1, s + 1), idx(r + 1, s)
            faces += [(a, b, c), (a, c, d)]
    if z_up:
        v = np.stack([v[:, 0], -v[:, 2], v[:, 1]], -1)
    last = len(v) - 1
    faces += [(last, idx(rings - 2, s), idx(rings - 2, s + 1)) for s in range(segments)]
    with open(path, "w") as f:
        f.write(f"ply\nformat ascii 1.0\nelement vertex {len(v)}\nproperty float x\n"
                f"property float y\nproperty float z\nelement face {len(faces)}\n"
                "property list uchar int vertex_indices\nend_header\n")
        f.writelines(f"{x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in v)
        f.writelines(f"3 {a} {b} {c}\n" for a, b, c in faces)
    return len(faces)


def section_thesis_scale(agents: int, res: int, vpls: int, area_samples: int,
                         candidates: int = 4, rings: int = 50, segments: int = 100):
    """The thesis' scale (§5: Animals, 951k polygons, 61k lights): ``agents`` capsules of
    ~10k triangles, ``area_samples`` area-light points, threshold 2%; frame 0 (with kernel
    compilation) and frame 1."""
    import os
    import tempfile

    with tempfile.TemporaryDirectory() as folder:
        mesh = os.path.join(folder, "capsule.ply")
        tris = capsule_ply(mesh, rings, segments)
        config = CrowdConfig(agents=agents, agent_mesh=mesh, width=res, height=res, frames=2,
                             vpls=vpls, area_samples=area_samples, threshold=0.02,
                             candidates=candidates)
        t = time.perf_counter()
        r = FrameRenderer(config)
        print(f"\n## thesis scale ({agents:,} agents × {tris:,} triangles = "
              f"{agents * tris / 1e6:.1f}M triangles, {len(r.direct_lights):,} direct lights, "
              f"{res}², threshold 2%, {candidates} candidates per face group; set-up "
              f"{time.perf_counter() - t:.1f} s wall, load {os.getloadavg()[0]:.1f})")
        print("| frame | wall s | CPU s | VPLs static / dynamic | mean cut size | "
              "shadow rays/px | peak RSS MB |")
        print("|---:|---:|---:|---:|---:|---:|---:|", flush=True)
        for f in (0, 1):
            c0, w0 = time.process_time(), time.perf_counter()
            st = r.render(f).stats
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            print(f"| {f} | {wall:.1f} | {cpu:.1f} | {int(st['vpls_static']):,} / "
                  f"{int(st['vpls_dynamic']):,} | {st['mean_cut_size']:.1f} | "
                  f"{st['shadow_rays_per_pixel']:.0f} | {rss:.0f} |", flush=True)


def section_parallel(base: CrowdConfig, frames: int, repeats: int):
    import os
    import tempfile

    from crowd.animate import animate

    cores = os.cpu_count() or 1
    config = dataclasses.replace(base, frames=frames)
    modes = {"serial": 1, "Dask, 2 workers": 2}
    if cores > 2:
        modes[f"Dask, {cores} workers"] = cores
    print(f"\n## parallel ({frames} frames, {base.width}², {base.agents} agents, {cores} cores,"
          f" load {os.getloadavg()[0]:.1f}; wall s, median of {repeats})")
    times = {name: [] for name in modes}
    for _ in range(repeats):
        for name, workers in modes.items():
            with tempfile.TemporaryDirectory() as out:
                t = time.perf_counter()
                s = animate(config, out, workers=workers, progress=False)
                times[name].append((time.perf_counter() - t, s["cluster_seconds"]))
    print("| run | wall s | of which Dask start-up | runs |")
    print("|---|---:|---:|---|")
    for name, t in times.items():
        wall, start = np.median(np.array(t), axis=0)
        print(f"| {name} | {wall:.1f} | {start:.1f} | "
              + ", ".join(f"{w:.1f}" for w, _ in t) + " |")


def config_overrides(pairs) -> dict:
    """``KEY=VALUE`` strings as CrowdConfig fields, each value of its field's type (``none``:
    None where the field allows it; tuples as Python literals)."""
    import ast

    fields = {f.name: f.type for f in dataclasses.fields(CrowdConfig)}
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or key not in fields:
            raise ValueError(f"--config {pair!r}: expected KEY=VALUE with KEY a CrowdConfig "
                             f"field ({', '.join(fields)})")
        kind = fields[key]
        if value.lower() == "none" and "None" in kind:
            out[key] = None
        elif kind.startswith("bool"):
            if value.lower() not in ("true", "false", "1", "0"):
                raise ValueError(f"--config {key}: {value!r} is not a bool; allowed: true, "
                                 "false, 1, 0")
            out[key] = value.lower() in ("true", "1")
        elif kind.startswith(("int", "float")):
            try:
                out[key] = (int if kind.startswith("int") else float)(value)
            except ValueError:
                raise ValueError(f"--config {key}: {value!r} is not {kind.split()[0]}") from None
        elif kind.startswith("tuple"):
            try:
                out[key] = ast.literal_eval(value)
            except (ValueError, SyntaxError):
                raise ValueError(f"--config {key}: {value!r} is not a Python tuple") from None
        else:
            out[key] = value
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sections", default="flicker,map,accuracy,geometry,scale")
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--agents", type=int, default=36)
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--vpls", type=int, default=4000)
    ap.add_argument("--scale-agents", default="12,36,100,1000")
    ap.add_argument("--scale-res", type=int, default=256)
    ap.add_argument("--geometry-agents", default="100,1000")
    ap.add_argument("--path-spp", type=int, default=4096, help="the accuracy section's path")
    ap.add_argument("--repeats", type=int, default=3, help="the parallel section's runs")
    ap.add_argument("--scenes", default="box,cbox",
                    help="error_flicker's scenes: box (built-in), cbox (the README example's)")
    ap.add_argument("--ref-cache", metavar="DIR",
                    help="error_flicker: keep the path references in DIR between runs")
    ap.add_argument("--ef-rows", help="error_flicker: which of its rows (indices, e.g. 0,3)")
    ap.add_argument("--ef-split", action="store_true",
                    help="error_flicker: also by layer (direct-light path references too) and "
                         "by distance to the agents")
    ap.add_argument("--thesis-agents", type=int, default=1000)
    ap.add_argument("--thesis-res", type=int, default=512)
    ap.add_argument("--thesis-lights", type=int, default=50_000, help="area-light points")
    ap.add_argument("--thesis-candidates", type=int, default=4,
                    help="candidate VPLs per face group of an agent")
    ap.add_argument("--config", action="append", default=[], metavar="KEY=VALUE",
                    help="a CrowdConfig field of the base config (repeatable; after --res, "
                         "--vpls, ...): flicker, error_flicker, map, accuracy, parallel")
    a = ap.parse_args(argv)
    base = CrowdConfig(agents=a.agents, width=a.res, height=a.res, frames=a.frames + 1,
                       vpls=a.vpls, area_samples=4096)
    try:
        base = dataclasses.replace(base, **config_overrides(a.config)).validate()
    except (ValueError, FileNotFoundError) as e:
        ap.error(str(e))
    sections = a.sections.split(",")
    if "flicker" in sections:
        section_flicker(base, a.frames)
    if "error_flicker" in sections:
        rows = [ERROR_FLICKER_ROWS[int(i)] for i in a.ef_rows.split(",")] if a.ef_rows else \
            ERROR_FLICKER_ROWS
        section_error_flicker(base, a.frames, a.path_spp, a.scenes.split(","), a.ref_cache,
                              rows, a.ef_split)
    if "map" in sections:
        section_map(base, a.frames)
    if "accuracy" in sections:
        section_accuracy(base, a.frames, a.path_spp)
    if "geometry" in sections:
        section_geometry([int(v) for v in a.geometry_agents.split(",")], max(a.frames, 3))
    if "parallel" in sections:
        section_parallel(base, a.frames, a.repeats)
    if "thesis_scale" in sections:
        section_thesis_scale(a.thesis_agents, a.thesis_res, a.vpls, a.thesis_lights,
                             a.thesis_candidates)
    if "scale" in sections:
        section_scale([int(v) for v in a.scale_agents.split(",")], a.scale_res, a.frames,
                      a.vpls)


if __name__ == "__main__":
    main()
