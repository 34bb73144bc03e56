"""Frame, statistics and video files of a crowd animation (thesis ch. 2, last step: "Frames go
to images / video").

Every file is written atomically: to a hidden temporary name in the same folder (``.NAME.tmp-PID-
TOKEN.EXT``), fsync'ed, then ``os.replace``d onto its final name, so a run killed at any instant
leaves only complete files under final names, plus at most a stray temporary per writer, which
:func:`remove_temporaries` deletes. A frame's PNG is written before its EXR: a frame is complete
exactly when ``frame_NNNN.exr`` exists.

EXR layout (one scanline part, float32): R, G, B = the final image; colour layers as
``direct.R/G/B``, ``indirect.R/G/B``; scalar layers as ``threshold.Y``, ``cut_size.Y``,
``shadow_rays.Y``. Header attributes: ``frame`` (int), ``seed`` (double: a seed up to 2³² − 1
does not fit EXR's int32, which the bindings wrap silently), ``stats.NAME`` (double, one per
statistic of the frame), ``crowd.worker`` (host:pid of the writer), ``crowd.config`` (the
CrowdConfig as JSON: a resumed run checks that old frames were made with the same parameters).

Compression ZIP: lossless for float32 (PXR24 keeps 24 bits, B44/DWA are lossy) and readable by
every EXR reader including ``mi.Bitmap``. Measured on a 256² lightcuts Cornell-box frame with
these 12 channels (2-core x86-64): ZIP 0.52 of raw size, PIZ 0.56 and 2-3x slower to write, ZIPS
0.54, RLE 0.75; ZSTD is smaller (0.38) but ``mi.Bitmap`` (mitsuba 3.9.1) cannot read it.
"""
from __future__ import annotations

import contextlib
import csv
import dataclasses
import itertools
import json
import math
import os
import re
import secrets
import socket

import numpy as np
import OpenEXR

import lightcuts  # noqa: F401  (configures LLVM and the variant before mitsuba is imported)
import mitsuba as mi

#: per-frame statistics columns, in this order, in frames.csv / frames.json
STAGES = ("geometry", "direct", "vpls", "map", "indirect", "mlaa", "write")
COUNTS = ("vpls_static", "vpls_dynamic", "mean_cut_size", "shadow_rays_per_pixel")
COLUMNS = ("frame",) + STAGES + COUNTS + ("worker",)
VIDEO = "animation.mp4"

_FRAME_FILE = re.compile(r"frame_(\d+)\.(exr|png)")
#: marks the temporaries of atomic writes (and probes): stray ones are deleted
TMP_MARK = ".tmp-"
_STATS = "stats."


def frame_path(out_dir: str, frame: int, ext: str) -> str:
    return os.path.join(out_dir, f"frame_{frame:04d}.{ext}")


def worker_id() -> str:
    """Who wrote a frame: ``host:pid`` (the same form for in-process and Dask workers)."""
    return f"{socket.gethostname()}:{os.getpid()}"


def config_json(config) -> str:
    return json.dumps(dataclasses.asdict(config), sort_keys=True)


@contextlib.contextmanager
def atomic_path(path: str):
    """Yields a temporary name next to ``path``; when the block succeeds the file is fsync'ed and
    renamed onto ``path`` (and the rename made durable), else the temporary is removed."""
    folder, name = os.path.split(path)
    stem, ext = os.path.splitext(name)
    tmp = os.path.join(folder, f".{stem}{TMP_MARK}{os.getpid()}-{secrets.token_hex(4)}{ext}")
    try:
        yield tmp
        _fsync(tmp)
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)
    _fsync(folder)


def _fsync(path: str) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def remove_temporaries(out_dir: str) -> list[str]:
    """Deletes the temporaries left by writers that were killed mid-write; returns their paths."""
    stray = [os.path.join(out_dir, n) for n in os.listdir(out_dir)
             if n.startswith(".") and TMP_MARK in n]
    for path in stray:
        with contextlib.suppress(FileNotFoundError):
            os.remove(path)
    return stray


def frame_files(out_dir: str, ext: str) -> dict[int, str]:
    """The ``frame_NNNN.EXT`` files of a folder by frame number (EXR: the complete frames)."""
    found = {}
    for name in os.listdir(out_dir):
        m = _FRAME_FILE.fullmatch(name)
        if m and m.group(2) == ext:
            found[int(m.group(1))] = os.path.join(out_dir, name)
    return found


def write_frame(out_dir: str, result, config) -> list[str]:
    """Writes ``frame_NNNN.png`` (sRGB preview) then ``frame_NNNN.exr`` (every layer, header with
    frame, seed, statistics); returns both paths."""
    channels = _channels(result)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
              "frame": int(result.frame), "seed": _double(config.seed),
              "crowd.worker": worker_id(), "crowd.config": config_json(config)}
    header.update({_STATS + k: _double(v) for k, v in result.stats.items()})
    png, exr = frame_path(out_dir, result.frame, "png"), frame_path(out_dir, result.frame, "exr")
    _write_png(png, np.ascontiguousarray(result.rgb, np.float32))
    with atomic_path(exr) as tmp, OpenEXR.File(header, channels) as f:
        f.write(tmp)
    return [png, exr]


def _double(value) -> np.ndarray:
    # the bindings store a 1-element float64 array as an EXR 'double' (a Python float: 'float')
    return np.array([float(value)], np.float64)


def _channels(result) -> dict[str, np.ndarray]:
    rgb = np.asarray(result.rgb, np.float32)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"frame {result.frame}: rgb has shape {rgb.shape}; allowed: (H, W, 3)")
    h, w = rgb.shape[:2]
    channels = {c: np.ascontiguousarray(rgb[..., i]) for i, c in enumerate("RGB")}
    for name, layer in result.layers.items():
        a = np.asarray(layer, np.float32)
        if a.shape == (h, w, 3):
            channels.update({f"{name}.{c}": np.ascontiguousarray(a[..., i])
                             for i, c in enumerate("RGB")})
        elif a.shape == (h, w):
            channels[f"{name}.Y"] = np.ascontiguousarray(a)
        else:
            raise ValueError(f"frame {result.frame}: layer '{name}' has shape {a.shape}; "
                             f"allowed: ({h}, {w}) or ({h}, {w}, 3)")
    return channels


def _write_png(path: str, rgb: np.ndarray) -> None:
    preview = mi.Bitmap(rgb).convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8,
                                     srgb_gamma=True)
    with atomic_path(path) as tmp:
        preview.write(tmp)


def read_frame(path: str) -> tuple[dict[str, np.ndarray], dict]:
    """Layers (``rgb`` and every named layer: (H, W, 3) or (H, W) float32) and the header
    (as :func:`read_header`)."""
    with _open_exr(path, separate_channels=True) as f:
        header = _header(path, f.header())
        pixels = {name: ch.pixels for name, ch in f.channels().items()}
    groups: dict[str, list[str]] = {}
    for name in pixels:
        layer, _, component = name.rpartition(".")
        groups.setdefault(layer or "rgb", []).append(component)
    layers = {layer: pixels[_prefix(layer) + "Y"] if comps == ["Y"]
              else np.stack([pixels[_prefix(layer) + c] for c in "RGB"], axis=-1)
              for layer, comps in groups.items()}
    return layers, header


def read_header(path: str) -> dict:
    """A frame's header without its pixels: ``frame``, ``seed``, ``worker``, ``config`` (dict),
    ``stats`` (dict), ``compression`` (name)."""
    with _open_exr(path, header_only=True) as f:
        return _header(path, f.header())


def _open_exr(path: str, **kwargs):
    try:
        return OpenEXR.File(path, **kwargs)
    except RuntimeError as e:
        raise ValueError(f"frame file {path} cannot be read ({e}); delete it and resume") from e


def _header(path: str, raw: dict) -> dict:
    try:
        return {"frame": raw["frame"], "seed": int(raw["seed"][0]),
                "worker": raw["crowd.worker"], "config": json.loads(raw["crowd.config"]),
                "compression": raw["compression"].name,
                "stats": {k[len(_STATS):]: float(v[0]) for k, v in raw.items()
                          if k.startswith(_STATS)}}
    except KeyError as e:
        raise ValueError(f"{path} is not a crowd frame (no header attribute {e})") from e


def _prefix(layer: str) -> str:
    return "" if layer == "rgb" else layer + "."


def stats_row(header: dict) -> dict:
    """The frames.csv row of a frame written by an earlier run, from its EXR header. Its write
    seconds are unknown (a file cannot hold the time taken to write itself)."""
    return {"frame": header["frame"], **header["stats"], "worker": header["worker"]}


def write_stats(out_dir: str, rows: list[dict]) -> tuple[str, str]:
    """``frames.csv`` and ``frames.json``: one row per frame, in frame order, the columns of
    :data:`COLUMNS` then any further statistics; a value not known is empty / null."""
    rows = sorted(rows, key=lambda r: r["frame"])
    extra = sorted({k for r in rows for k in r} - set(COLUMNS))
    columns = list(COLUMNS) + extra
    table = [{c: _json_value(r.get(c)) for c in columns} for r in rows]
    csv_path, json_path = os.path.join(out_dir, "frames.csv"), os.path.join(out_dir, "frames.json")
    with atomic_path(csv_path) as tmp, open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, columns)
        writer.writeheader()
        writer.writerows({c: "" if v is None else v for c, v in row.items()} for row in table)
    with atomic_path(json_path) as tmp, open(tmp, "w") as f:
        json.dump(table, f, indent=1)
    return csv_path, json_path


def _json_value(v):
    # NaN / inf are not JSON
    return None if isinstance(v, float) and not math.isfinite(v) else v


def write_video(out_dir: str, fps: float, frames=None) -> str:
    """``animation.mp4`` (H.264, yuv420p) from the PNGs of the complete frames in frame order
    (of ``frames`` only, when given);
    odd sizes are padded by one edge row / column, as yuv420p needs even dimensions."""
    import imageio_ffmpeg

    done = frame_files(out_dir, "exr")
    frames = sorted(done if frames is None else set(frames) & done.keys())
    if not frames:
        raise ValueError(f"write_video: no complete frame in {out_dir}")
    images = (np.array(mi.Bitmap(frame_path(out_dir, f, "png"))) for f in frames)
    first = next(images)
    h, w = first.shape[:2]
    pad = ((0, h % 2), (0, w % 2), (0, 0))
    path = os.path.join(out_dir, VIDEO)
    with atomic_path(path) as tmp:
        writer = imageio_ffmpeg.write_frames(tmp, (w + w % 2, h + h % 2), fps=fps,
                                             pix_fmt_out="yuv420p", macro_block_size=2)
        writer.send(None)
        try:
            for frame, img in zip(frames, itertools.chain([first], images)):
                if img.shape != first.shape:
                    raise ValueError(f"write_video: frame {frame} is {img.shape}, "
                                     f"frame {frames[0]} is {first.shape}")
                writer.send(np.ascontiguousarray(np.pad(img, pad, mode="edge")))
        finally:
            writer.close()
    return path
