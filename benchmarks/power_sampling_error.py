"""Light-set error against area_samples on three lamps of equal power (areas 1 : 1/625 :
1/10,000, 0.35 above a diffuse floor): the set's irradiance at 32² floor points seen by a
camera above (the exact sum over its point lights, no rendering noise) against the
numerically exact integral over the lamps. Per count, 8 seeds: each lamp's region mean
error (bias ± rms) and the per-point rms and worst error.

    .venv/bin/python benchmarks/power_sampling_error.py 64 256 1024 4096 16384 65536
"""
import json
import sys

import mitsuba as mi
import numpy as np

import lightcuts
from lightcuts.lights.emitters import light_set_from_scene
from lightcuts.lights.light_set import Kind

T = mi.ScalarTransform4f
RES, HEIGHT = 32, 0.35
LAMPS = ((-1.0, 0.02, 2500.0), (1.0, 0.5, 4.0), (0.0, 0.005, 40000.0))  # x, half size, L


def scene():
    d = {"type": "scene"}
    for k, (x, h, radiance) in enumerate(LAMPS):
        d[f"lamp{k}"] = {"type": "rectangle",
                         "to_world": T().translate([x, HEIGHT, 0]).rotate([1, 0, 0], 90).scale(h),
                         "emitter": {"type": "area",
                                     "radiance": {"type": "rgb", "value": [radiance] * 3}}}
    return lightcuts.load_dict(d)


def exact_irradiance(px, pz):
    """∫ L cosθ_lamp cosθ_floor / r² dA over each downward-facing lamp (fine grid)."""
    total = np.zeros_like(px)
    for x0, h, radiance in LAMPS:
        k = 64 if h > 0.1 else 8
        g = (np.arange(k) + 0.5) / k * 2 - 1
        for a in x0 + h * g:
            for b in h * g:
                r2 = (a - px) ** 2 + (b - pz) ** 2 + HEIGHT ** 2
                total += radiance * HEIGHT ** 2 / r2 ** 2 * (2 * h / k) ** 2
    return total


def main(counts):
    s = scene()
    c = (np.arange(RES) + 0.5) / RES * 4 - 2
    px, pz = np.meshgrid(c, c, indexing="xy")
    seen = np.ones_like(px, bool)  # points not under a lamp's footprint
    for x0, h, _ in LAMPS:
        seen &= ~((np.abs(px - x0) < h + 0.07) & (np.abs(pz) < h + 0.07))
    p = np.stack([px[seen], np.zeros(seen.sum()), pz[seen]], -1)
    exact = exact_irradiance(px, pz)[seen]
    regions = {name: np.abs(p[:, 0] - x0) < r for name, x0, r in
               (("small", -1.0, 0.5), ("smallest", 0.0, 0.3), ("large", 1.0, 0.5))}
    for n in counts:
        rows = []
        for seed in range(8):
            g = light_set_from_scene(s, area_samples=n, seed=seed).groups[Kind.COSINE].numpy()
            q, axis = g["position"].astype(np.float64), g["axis"].astype(np.float64)
            d = q[None] - p[:, None]
            r2 = (d ** 2).sum(-1)
            cos_l = np.maximum(-(d * axis[None]).sum(-1), 0) / np.sqrt(r2)
            est = (g["intensity"].astype(np.float64).mean(1)[None] * cos_l
                   * np.maximum(d[..., 1], 0) / np.sqrt(r2) / r2).sum(1)
            rel = est / exact - 1
            row = {k: est[m].mean() / exact[m].mean() - 1 for k, m in regions.items()}
            row.update(point_rms=np.sqrt(np.mean(rel ** 2)), point_max=np.abs(rel).max())
            rows.append(row)
        print(n, json.dumps({k: f"{np.mean([r[k] for r in rows]):+.4f} ± "
                                f"{np.sqrt(np.mean([r[k] ** 2 for r in rows])):.4f}"
                             for k in rows[0]}), flush=True)


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [256, 1024, 4096, 16384])
