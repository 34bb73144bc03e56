"""Renders the README's crowd figure: a frame of the default crowd with its direct and
indirect layers, the feeler-ray threshold map and the cut size per pixel.

    .venv/bin/python benchmarks/crowd_figure.py [--agents 36] [--res 256] [--out docs]

Writes <out>/crowd_frame.png and prints the frame's statistics.
"""
from __future__ import annotations

import argparse
import pathlib

import lightcuts  # noqa: F401  (LLVM and the variant first)
import matplotlib
import numpy as np

from crowd.config import CrowdConfig
from crowd.frame import FrameRenderer

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]


def srgb(x):
    x = np.clip(x, 0, None)
    return np.clip(np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055),
                   0, 1)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--agents", type=int, default=36)
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--frame", type=int, default=12)
    ap.add_argument("--out", default=str(ROOT / "docs"))
    a = ap.parse_args(argv)
    config = CrowdConfig(agents=a.agents, width=a.res, height=a.res, frames=a.frame + 1)
    res = FrameRenderer(config).render(a.frame)
    fig, axes = plt.subplots(1, 5, figsize=(20, 4.4), constrained_layout=True)
    for ax, (name, img) in zip(axes, (("frame (MLAA)", res.rgb), ("direct", res.layers["direct"]),
                                      ("indirect (VPLs)", res.layers["indirect"]))):
        ax.imshow(srgb(img))
        ax.set_title(name)
    im = axes[3].imshow(res.layers["threshold"], cmap="viridis",
                        vmin=config.t_min, vmax=config.t_max)
    axes[3].set_title("threshold map (indirect)")
    fig.colorbar(im, ax=axes[3], shrink=0.8)
    im = axes[4].imshow(res.layers["cut_size"], cmap="magma")
    axes[4].set_title(f"cut size, both passes (mean {res.stats['mean_cut_size']:.0f})")
    fig.colorbar(im, ax=axes[4], shrink=0.8)
    for ax in axes:
        ax.set_axis_off()
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "crowd_frame.png", dpi=64)
    s = res.stats
    print(f"{out / 'crowd_frame.png'}: VPLs {s['vpls_static']:,} static / "
          f"{s['vpls_dynamic']:,} on agents, shadow rays/px {s['shadow_rays_per_pixel']:.0f}, "
          + ", ".join(f"{k} {s[k]:.2f} s" for k in ("direct", "vpls", "map", "indirect")))


if __name__ == "__main__":
    main()
