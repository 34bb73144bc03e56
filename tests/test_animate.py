"""The animation layer (crowd/output.py, crowd/animate.py, crowd/cli.py): frame files and their
round trip, statistics, video, atomic writes and resume after a real ``kill -9``, a local Dask
cluster against a serial run bit for bit, a killed Dask worker, bad input before any frame.

The frames come from ``FakeRenderer``, a deterministic stand-in for crowd.frame.FrameRenderer
(images from (config, frame), a sleep per sample to simulate work). The ``renderer_factory``
fixture is the one line that switches every test to the real renderer. The kill-and-resume
test (``any_factory``) runs with both: ids ``fake`` (whose timing makes the kill land
mid-write) and ``real``; the Dask tests (cluster bit-exactness, killed worker) with the real
renderer only (``real_factory``): a cluster's start-up is their cost, and the real frames are
the stronger check. ``real`` is skipped while FrameRenderer.render is not implemented.
"""
from __future__ import annotations

import concurrent.futures
import csv
import dataclasses
import functools
import json
import os
import pickle
import signal
import subprocess
import sys
import time

import imageio_ffmpeg
import mitsuba as mi
import numpy as np
import pytest

import crowd.frame
from crowd import output
from crowd.animate import animate
from crowd.cli import config_from_args, register
from crowd.config import CrowdConfig
from crowd.frame import FrameResult

TESTS = os.path.dirname(os.path.abspath(__file__))
#: seconds of simulated work per sample per pixel of a fake frame
FAKE_SECONDS = 0.15
#: odd sizes: the video pads to even ones
SMALL = CrowdConfig(frames=4, width=33, height=25, agents=4, area_samples=256, env_samples=256,
                    vpls=64, feelers=4, seed=7)
TIMING = set(output.STAGES)
BOUND = 180  # seconds any one animation of these tests may take


class FakeRenderer:
    """Stand-in for crowd.frame.FrameRenderer: a pattern moving 3 pixels a frame with 5% noise
    seeded by (seed, frame), every layer and statistic; sleeps spp × FAKE_SECONDS."""
    SECONDS = FAKE_SECONDS

    def __init__(self, config: CrowdConfig):
        self.config = config.validate()

    def render(self, frame: int) -> FrameResult:
        c = self.config
        t = time.perf_counter()
        rng = np.random.default_rng([c.seed, frame])
        y, x = np.mgrid[0:c.height, 0:c.width].astype(np.float32)
        wave = 0.5 + 0.5 * np.sin((x + 3 * frame) / 4) * np.cos(y / 6)
        direct = np.stack([wave, wave ** 2, 1 - wave], axis=-1)
        direct *= rng.uniform(0.95, 1.05, direct.shape).astype(np.float32)
        indirect = 0.25 * direct[::-1]
        cut = np.floor(1 + 99 * wave).astype(np.float32)
        layers = {"direct": direct, "indirect": indirect, "cut_size": cut,
                  "threshold": np.full_like(wave, c.t_min), "shadow_rays": 0.8 * cut}
        time.sleep(c.spp * self.SECONDS)
        stats = {"geometry": 0.0, "direct": time.perf_counter() - t, "vpls": 0.0, "map": 0.0,
                 "indirect": 0.0, "mlaa": 0.0, "vpls_static": float(c.vpls),
                 "vpls_dynamic": float(frame), "mean_cut_size": float(cut.mean()),
                 "shadow_rays_per_pixel": float(layers["shadow_rays"].mean())}
        return FrameResult(frame, direct + indirect, layers, stats)


class InstantRenderer(FakeRenderer):
    """FakeRenderer's frames without its sleep: the serial references that the kill, resume
    and cluster runs are compared with need no simulated work (only their layers and counts
    are compared, not their times)."""
    SECONDS = 0.0


def _reference_factory(factory):
    return InstantRenderer if factory is FakeRenderer else factory


class NeverRenderer:
    """A factory for the bad-input tests: an error must come before any renderer is made."""

    def __init__(self, config):
        raise AssertionError("a renderer was made although the input is invalid")


@pytest.fixture
def renderer_factory():
    return FakeRenderer  # the real renderer: return crowd.frame.FrameRenderer


@functools.lru_cache(maxsize=1)
def _real_renderer_missing() -> str:
    try:
        crowd.frame.FrameRenderer(SMALL).render(0)
    except NotImplementedError:
        return "crowd.frame.FrameRenderer.render is not implemented yet"
    return ""


@pytest.fixture(params=["fake", "real"])
def any_factory(request, renderer_factory):
    if request.param == "fake":
        return renderer_factory
    if _real_renderer_missing():
        pytest.skip(_real_renderer_missing())
    return crowd.frame.FrameRenderer


@pytest.fixture
def real_factory():
    if _real_renderer_missing():
        pytest.skip(_real_renderer_missing())
    return crowd.frame.FrameRenderer


#: frames of the shared serial run of real frames (``real_serial``)
REAL_FRAMES = 8


@pytest.fixture(scope="module")
def real_serial(tmp_path_factory):
    """One serial run of REAL_FRAMES real frames of SMALL, the reference of the real kill,
    cluster and killed-worker runs (a frame does not depend on the total, so a shorter run compares with its
    first frames): one serial animation instead of one per test."""
    if _real_renderer_missing():
        pytest.skip(_real_renderer_missing())
    out = str(tmp_path_factory.mktemp("real_serial"))
    _bounded(animate, dataclasses.replace(SMALL, frames=REAL_FRAMES), out, workers=1,
             progress=False, renderer_factory=crowd.frame.FrameRenderer)
    return out


def _bounded(fn, *args, timeout=BOUND, **kwargs):
    """fn(*args, **kwargs) in a thread, failing after ``timeout`` seconds instead of hanging."""
    pool = concurrent.futures.ThreadPoolExecutor(1)
    try:
        return pool.submit(fn, *args, **kwargs).result(timeout=timeout)
    finally:
        pool.shutdown(wait=False, cancel_futures=True)


def _temporaries(folder) -> list[str]:
    return [n for n in os.listdir(folder) if output.TMP_MARK in n]


def _assert_same_frames(a, b, frames):
    """Every layer of every frame equal bit for bit, and the statistics other than times."""
    for f in range(frames):
        la, ha = output.read_frame(output.frame_path(a, f, "exr"))
        lb, hb = output.read_frame(output.frame_path(b, f, "exr"))
        assert la.keys() == lb.keys()
        for name in la:
            assert la[name].tobytes() == lb[name].tobytes(), (f, name)
        counts = {k: v for k, v in ha["stats"].items() if k not in TIMING}
        assert counts == {k: v for k, v in hb["stats"].items() if k not in TIMING}
        png_a = np.array(mi.Bitmap(output.frame_path(a, f, "png")))
        assert np.array_equal(png_a, np.array(mi.Bitmap(output.frame_path(b, f, "png"))))


def _video_frames(path) -> tuple[tuple[int, int], list[np.ndarray]]:
    reader = imageio_ffmpeg.read_frames(path)
    meta = reader.__next__()
    w, h = meta["size"]
    return (w, h), [np.frombuffer(b, np.uint8).reshape(h, w, 3) for b in reader]


# --- files -----------------------------------------------------------------------------------

def _srgb8(linear):
    """sRGB transfer function (IEC 61966-2-1), written out independently of mi.Bitmap."""
    c = np.clip(linear, 0, 1)
    s = np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)
    return np.round(255 * s)


def test_frame_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    h, w = 5, 7
    layers = {"direct": rng.random((h, w, 3), np.float32),
              "indirect": rng.random((h, w, 3), np.float32) * 1e-6,
              "threshold": rng.random((h, w), np.float32),
              "cut_size": rng.integers(1, 1000, (h, w)).astype(np.float32),
              "shadow_rays": rng.random((h, w), np.float32) * 1e4}
    rgb = layers["direct"] + layers["indirect"]
    stats = {"direct": 0.1 + 1e-12, "mean_cut_size": 98.123456789, "vpls_static": 4000.0}
    config = dataclasses.replace(SMALL, seed=2**32 - 1)
    written = output.write_frame(str(tmp_path), FrameResult(12, rgb, layers, stats), config)

    assert [os.path.basename(p) for p in written] == ["frame_0012.png", "frame_0012.exr"]
    assert sorted(os.listdir(tmp_path)) == ["frame_0012.exr", "frame_0012.png"]
    back, header = output.read_frame(written[1])
    assert back.keys() == {"rgb", *layers}
    assert back["rgb"].tobytes() == rgb.tobytes()
    for name, layer in layers.items():
        assert back[name].dtype == np.float32 and back[name].tobytes() == layer.tobytes()
    assert header["frame"] == 12 and header["seed"] == 2**32 - 1
    assert header["stats"] == stats  # doubles, exactly
    assert header["compression"] == "ZIP_COMPRESSION"
    assert header["config"] == json.loads(json.dumps(dataclasses.asdict(config)))
    assert header["worker"] == output.worker_id()
    assert output.read_header(written[1]) == header
    png = np.array(mi.Bitmap(written[0]))
    assert png.dtype == np.uint8 and png.shape == (h, w, 3)
    assert np.abs(png - _srgb8(rgb)).max() <= 1


def test_bad_layer_writes_nothing(tmp_path):
    result = FrameResult(0, np.zeros((4, 4, 3), np.float32),
                         {"threshold": np.zeros((4, 5), np.float32)}, {})
    with pytest.raises(ValueError, match=r"layer 'threshold' has shape \(4, 5\)"):
        output.write_frame(str(tmp_path), result, SMALL)
    assert os.listdir(tmp_path) == []


def test_unreadable_frame_is_named(tmp_path):
    bad = tmp_path / "frame_0000.exr"
    bad.write_bytes(b"\x76\x2f\x31\x01" + bytes(100))
    with pytest.raises(ValueError, match="frame_0000.exr cannot be read"):
        output.read_header(str(bad))


# --- a whole animation -----------------------------------------------------------------------

def test_animation_outputs(tmp_path, renderer_factory):
    summary = _bounded(animate, SMALL, str(tmp_path), workers=1, progress=False,
                       renderer_factory=renderer_factory)
    n = SMALL.frames
    assert summary["rendered"] == list(range(n)) and summary["skipped"] == []
    assert sorted(output.frame_files(str(tmp_path), "exr")) == list(range(n))
    assert sorted(output.frame_files(str(tmp_path), "png")) == list(range(n))
    assert _temporaries(tmp_path) == []

    with open(summary["csv"], newline="") as f:
        table = list(csv.DictReader(f))
    with open(summary["json"]) as f:
        rows = json.load(f)
    assert list(table[0])[:len(output.COLUMNS)] == list(output.COLUMNS)
    assert [int(r["frame"]) for r in table] == [r["frame"] for r in rows] == list(range(n))
    for row, line in zip(rows, table):
        layers, header = output.read_frame(output.frame_path(str(tmp_path), row["frame"], "exr"))
        # the statistic against the layer it summarises
        assert row["mean_cut_size"] == pytest.approx(float(layers["cut_size"].mean()), rel=1e-6)
        assert row["write"] > 0 and row["worker"] == header["worker"]
        assert {k: float(line[k]) for k in header["stats"]} == header["stats"]

    size, video = _video_frames(summary["video"])
    assert size == (34, 26) and len(video) == n
    pngs = [np.array(mi.Bitmap(output.frame_path(str(tmp_path), f, "png"))).astype(float)
            for f in range(n)]
    for k, img in enumerate(video):
        # in frame order: each video frame is nearest to its own PNG (lossy H.264, 4:2:0)
        errors = [np.abs(img[:25, :33] - p).mean() for p in pngs]
        assert int(np.argmin(errors)) == k and errors[k] < 10


# --- atomic writes and resume after kill -9 --------------------------------------------------

_DRIVER = """
import pickle, sys
sys.path.insert(0, sys.argv[3])
from crowd.animate import animate
from test_animate import FakeRenderer
animate(pickle.loads(bytes.fromhex(sys.argv[1])), sys.argv[2], workers=1, progress=False,
        renderer_factory=FakeRenderer)
"""


def _command(config, out_dir, factory) -> list[str]:
    """The killed run: the python driver for the fake, ``lightcuts animate`` for the real one."""
    if factory is FakeRenderer:
        return [sys.executable, "-c", _DRIVER, pickle.dumps(config).hex(), out_dir, TESTS]
    params = []
    for field in dataclasses.fields(CrowdConfig):
        value = getattr(config, field.name)
        if value != field.default:
            text = ",".join(map(str, value)) if isinstance(value, tuple) else str(value)
            params += ["-P", f"{field.name}={text}"]
    return [sys.executable, "-m", "lightcuts.tools.cli", "animate", "--out", out_dir, "--workers", "1",
            *params]


def _kill_mid_run(command, out_dir, frames) -> bool:
    """Starts the run, waits for its first complete frame, then for a write in progress (for
    at most 2 s), and kills its whole process group with SIGKILL. True: killed mid-write."""
    proc = subprocess.Popen(command, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + BOUND
        while not (os.path.isdir(out_dir) and output.frame_files(out_dir, "exr")):
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "no frame was completed in time"
            time.sleep(0.005)
        deadline = time.monotonic() + 2
        while not _temporaries(out_dir) and time.monotonic() < deadline:
            time.sleep(0.0005)
        assert len(output.frame_files(out_dir, "exr")) < frames, "the run ended before the kill"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    return bool(_temporaries(out_dir))


def test_resume_after_kill(tmp_path, any_factory, request):
    """Runnable with the real renderer (id ``real``, through ``lightcuts animate``; its
    reference is ``real_serial``)."""
    config = dataclasses.replace(SMALL, frames=REAL_FRAMES)
    killed = str(tmp_path / "killed")
    if any_factory is FakeRenderer:
        reference = str(tmp_path / "reference")
        _bounded(animate, config, reference, workers=1, progress=False,
                 renderer_factory=_reference_factory(any_factory))
    else:
        reference = request.getfixturevalue("real_serial")
    mid_write = _kill_mid_run(_command(config, killed, any_factory), killed, config.frames)
    # with the fake, the poll always catches a write in progress: the kill lands mid-write
    assert mid_write or any_factory is not FakeRenderer

    # only complete files under final names: every EXR and PNG reads back whole
    done = output.frame_files(killed, "exr")
    assert done.keys() <= output.frame_files(killed, "png").keys()
    for f, path in done.items():
        layers, header = output.read_frame(path)
        assert header["frame"] == f and layers["rgb"].shape == (25, 33, 3)
    for path in output.frame_files(killed, "png").values():
        assert np.array(mi.Bitmap(path)).shape == (25, 33, 3)
    kept = {f: (os.stat(p).st_ino, os.stat(p).st_mtime_ns) for f, p in done.items()}

    summary = _bounded(animate, config, killed, workers=1, resume=True, progress=False,
                       renderer_factory=any_factory)
    assert summary["skipped"] == sorted(done)
    assert summary["rendered"] == [f for f in range(config.frames) if f not in done]
    assert {f: (os.stat(p).st_ino, os.stat(p).st_mtime_ns) for f, p in done.items()} == kept
    assert _temporaries(killed) == []
    _assert_same_frames(reference, killed, config.frames)
    with open(summary["json"]) as f:
        rows = json.load(f)
    assert [r["frame"] for r in rows] == list(range(config.frames))
    for r in rows:
        # the kept frames' statistics come back from their headers; their write time is unknown
        stats = output.read_header(output.frame_path(killed, r["frame"], "exr"))["stats"]
        assert {k: r[k] for k in stats} == stats
        assert (r["write"] is None) == (r["frame"] in done)
    assert len(_video_frames(summary["video"])[1]) == config.frames


def test_resume_extends_an_animation(tmp_path, renderer_factory):
    """``--resume --frames 5`` after 3 frames renders frames 3 and 4 (a frame does not depend on
    the total) and the result equals a 5-frame run; other parameters are still refused."""
    short, full = str(tmp_path / "short"), str(tmp_path / "full")
    config = dataclasses.replace(SMALL, frames=5)
    _bounded(animate, config, full, workers=1, progress=False,
             renderer_factory=_reference_factory(renderer_factory))
    _bounded(animate, dataclasses.replace(config, frames=3), short, workers=1, progress=False,
             renderer_factory=_reference_factory(renderer_factory))
    summary = _bounded(animate, config, short, workers=1, resume=True, progress=False,
                       renderer_factory=_reference_factory(renderer_factory))
    assert summary["skipped"] == [0, 1, 2] and summary["rendered"] == [3, 4]
    _assert_same_frames(full, short, 5)
    assert len(_video_frames(summary["video"])[1]) == 5
    with pytest.raises(ValueError, match="fps = 24.0, now 12.0"):
        animate(dataclasses.replace(config, fps=12.0, frames=6), short, workers=1, resume=True,
                renderer_factory=NeverRenderer)


def test_task_finds_its_frame_complete(tmp_path):
    """A frame task re-run after its worker died, whose frame that worker had written: nothing
    is rendered again and the row is the file's own, naming the worker that wrote it."""
    from crowd.animate import _complete_frame, _frame_task

    config = dataclasses.replace(SMALL, frames=2)
    _bounded(animate, config, str(tmp_path), workers=1, progress=False,
             renderer_factory=InstantRenderer)
    path = output.frame_path(str(tmp_path), 1, "exr")
    header = output.read_header(path)
    before = os.stat(path).st_mtime_ns
    row = _frame_task(NeverRenderer, config, str(tmp_path), 1, {})
    assert row == output.stats_row(header) and row["worker"] == header["worker"]
    assert os.stat(path).st_mtime_ns == before
    # a file from other parameters, or none, is no complete frame: the task renders
    assert _complete_frame(str(tmp_path), 1, dataclasses.replace(config, seed=8)) is None
    assert _complete_frame(str(tmp_path), 2, config) is None


# --- Dask ------------------------------------------------------------------------------------

def test_local_cluster_matches_serial(tmp_path, real_factory, real_serial):
    """Two worker processes against a serial run (``real_serial``'s first frames): every layer
    of every real frame bit for bit."""
    parallel = str(tmp_path / "parallel")
    config = dataclasses.replace(SMALL, frames=6)
    summary = _bounded(animate, config, parallel, workers=2, progress=False,
                       renderer_factory=real_factory)
    assert summary["rendered"] == list(range(config.frames))
    _assert_same_frames(real_serial, parallel, config.frames)
    with open(summary["json"]) as f:
        workers = {r["worker"] for r in json.load(f)}
    assert len(workers) == 2 and output.worker_id() not in workers


def test_killed_worker_still_yields_every_frame(tmp_path, real_factory, real_serial):
    """SIGKILL of a Dask worker process while it renders (real frames, against
    ``real_serial``; at this size a frame's cost is its fixed part: 4 indirect spp took 7%
    longer than 1)."""
    from distributed import Client, LocalCluster

    config = dataclasses.replace(SMALL, frames=REAL_FRAMES)
    out = str(tmp_path / "out")
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        pool = concurrent.futures.ThreadPoolExecutor(1)
        run = pool.submit(animate, config, out, cluster=cluster.scheduler_address,
                          progress=False, renderer_factory=real_factory)
        deadline = time.monotonic() + BOUND
        while not (os.path.isdir(out) and output.frame_files(out, "exr")):
            assert not run.done(), run.exception()
            assert time.monotonic() < deadline, "no frame was completed in time"
            time.sleep(0.01)
        busy = [a for a, keys in client.processing().items() if keys]
        assert busy, "no worker was rendering when the first frame was complete"
        survivor = next(a for a in client.scheduler_info()["workers"] if a != busy[0])
        pid = client.run(os.getpid, workers=busy[:1])[busy[0]]
        os.kill(pid, signal.SIGKILL)
        # frames complete at the kill are never rendered again (same file, same inode)
        kept = {f: (os.stat(p).st_ino, os.stat(p).st_mtime_ns)
                for f, p in output.frame_files(out, "exr").items()}
        summary = run.result(timeout=BOUND)
        pool.shutdown()
        assert pid not in client.run(os.getpid).values()
        # workers × Dr.Jit threads = cores
        threads = client.run(_drjit_threads, workers=[survivor])[survivor]
        assert threads == max(1, os.cpu_count() // 2)
    assert summary["rendered"] == list(range(config.frames))
    assert _temporaries(out) == []
    for f, stat in kept.items():
        p = output.frame_path(out, f, "exr")
        assert (os.stat(p).st_ino, os.stat(p).st_mtime_ns) == stat, f
    with open(summary["json"]) as f:
        rows = json.load(f)
    # the CSV credits each frame to the process that wrote its file
    assert [r["worker"] for r in rows] == [
        output.read_header(output.frame_path(out, r["frame"], "exr"))["worker"] for r in rows]
    assert len(_video_frames(summary["video"])[1]) == config.frames
    _assert_same_frames(real_serial, out, config.frames)


def _drjit_threads() -> int:
    import drjit

    return drjit.thread_count()


class _Client:
    """Stand-in for a distributed.Client of a remote cluster: two workers on host a (4 cores),
    one on host b (8 cores) that does not see the output folder."""
    workers = {"tcp://10.0.0.1:4001": 4, "tcp://10.0.0.1:4002": 4, "tcp://10.0.0.2:4001": 8}

    def run(self, fn, *args):
        if fn is os.cpu_count:
            return dict(self.workers)
        return {a: fn(*args) and a != "tcp://10.0.0.2:4001" for a in self.workers}

    def scheduler_info(self):
        return {"workers": {a: {} for a in self.workers}}


def test_default_workers_never_slower_than_serial(tmp_path, monkeypatch):
    """Serial where a cluster was measured not to pay (2 cores; few frames), a worker per 4
    cores and 8 frames beyond; animate with no workers given follows it."""
    from crowd.animate import default_workers

    assert [default_workers(f, c) for f, c in ((8, 2), (1000, 2), (8, 16), (24, 16),
                                               (1000, 16), (16, 8))] == [1, 1, 1, 3, 4, 2]
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    summary = animate(dataclasses.replace(SMALL, frames=2), str(tmp_path), progress=False,
                      renderer_factory=InstantRenderer)
    assert summary["workers"] == 1 and summary["cluster_seconds"] == 0.0


def test_threads_per_worker_share_the_host():
    from crowd.animate import _threads_by_host

    assert _threads_by_host(_Client()) == {"10.0.0.1": 2, "10.0.0.2": 8}


def test_output_folder_must_be_shared(tmp_path):
    from crowd.animate import _check_shared_folder

    with pytest.raises(ValueError, match="not visible from Dask worker.s. tcp://10.0.0.2:4001"):
        _check_shared_folder(_Client(), str(tmp_path))
    assert os.listdir(tmp_path) == []


def test_cluster_without_workers_is_an_error(tmp_path, monkeypatch):
    from distributed import LocalCluster

    import crowd.animate

    monkeypatch.setattr(crowd.animate, "WORKER_WAIT_SECONDS", 1)
    with LocalCluster(n_workers=0, dashboard_address=None) as cluster:
        with pytest.raises(RuntimeError, match="no worker joined Dask scheduler"):
            _bounded(animate, SMALL, str(tmp_path), cluster=cluster.scheduler_address,
                     renderer_factory=NeverRenderer, timeout=60)
    assert os.listdir(tmp_path) == []


# --- bad input, before any frame -------------------------------------------------------------

@pytest.mark.parametrize("change, error, match", [
    ({"t_min": 0.1, "t_max": 0.05}, ValueError, "t_min = 0.1 is larger than t_max"),
    ({"w_depth": -1.0}, ValueError, "'w_depth' = -1.0"),
    ({"random_weight": -0.5}, ValueError, "random_weight = -0.5"),
    ({"agent_mesh": "/nonexistent/agent.obj"}, FileNotFoundError, "agent_mesh not found"),
])
def test_bad_config_renders_nothing(tmp_path, change, error, match):
    out = tmp_path / "out"
    with pytest.raises(error, match=match):
        animate(dataclasses.replace(SMALL, **change), str(out), workers=1,
                renderer_factory=NeverRenderer)
    assert not out.exists()


def test_unwritable_folder_is_named(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    out = blocker / "frames"  # root ignores permissions, not a file in the path
    with pytest.raises(ValueError, match=f"output folder '{out}' cannot be created"):
        animate(SMALL, str(out), workers=1, renderer_factory=NeverRenderer)
    assert blocker.read_text() == ""


@pytest.mark.parametrize("kwargs, match", [
    ({"workers": 0}, "workers = 0 is invalid"),
    ({"workers": 2, "cluster": "tcp://127.0.0.1:8786"}, "not both"),
])
def test_bad_workers(tmp_path, kwargs, match):
    with pytest.raises(ValueError, match=match):
        animate(SMALL, str(tmp_path), renderer_factory=NeverRenderer, **kwargs)
    assert os.listdir(tmp_path) == []


def test_existing_frames_need_resume_with_same_config(tmp_path, renderer_factory):
    config = dataclasses.replace(SMALL, frames=2)
    _bounded(animate, config, str(tmp_path), workers=1, progress=False,
             renderer_factory=renderer_factory)
    before = {n: os.stat(tmp_path / n).st_mtime_ns for n in os.listdir(tmp_path)}
    with pytest.raises(ValueError, match="already holds frames; continue them with resume"):
        animate(config, str(tmp_path), workers=1, renderer_factory=NeverRenderer)
    with pytest.raises(ValueError, match="other parameters .*seed = 7, now 8"):
        animate(dataclasses.replace(config, seed=8), str(tmp_path), workers=1, resume=True,
                renderer_factory=NeverRenderer)
    assert {n: os.stat(tmp_path / n).st_mtime_ns for n in os.listdir(tmp_path)} == before
    summary = animate(config, str(tmp_path), workers=1, resume=True, progress=False,
                      renderer_factory=NeverRenderer)  # nothing missing: nothing rendered
    assert summary["rendered"] == [] and summary["skipped"] == [0, 1]


# --- command line ----------------------------------------------------------------------------

def _parse(argv):
    import argparse

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    return config_from_args(parser.parse_args(["animate", *argv]))


def test_cli_options_and_typed_params():
    config = _parse(["scene.xml", "--out", "d", "--agents", "12", "--res", "64x32",
                     "--no-mlaa", "--random-vpls", "-P", "t_max=0.08", "-P",
                     "atten_dynamic=0,0.5,1", "-P", "threshold_map=off", "-P", "region=none",
                     "--up", "z", "--agent-up", "z",
                     "--camera-path", "0,0,1,3,0,0,0;8,1,1,3,0,0,0"])
    assert config == CrowdConfig(scene="scene.xml", agents=12, width=64, height=32, mlaa=False,
                                 stable=False, t_max=0.08, atten_dynamic=(0.0, 0.5, 1.0),
                                 threshold_map=False, region=None, up="z", agent_up="z",
                                 camera_path=((0, 0, 1, 3, 0, 0, 0), (8, 1, 1, 3, 0, 0, 0)))


def test_cli_low_flicker_sets_its_fields_and_p_overrides_them():
    base = _parse(["--out", "d"])
    config = _parse(["--out", "d", "--low-flicker", "-P", "clamp=0.02"])
    assert (config.vpls, config.max_cut, config.direct_spp, config.clamp) == (16000, 4000, 64, 0.02)
    assert dataclasses.replace(config, vpls=base.vpls, max_cut=base.max_cut,
                               direct_spp=base.direct_spp, clamp=base.clamp) == base


@pytest.mark.parametrize("argv, match", [
    (["-P", "bogus=1"], "unknown parameter; valid: scene, region, up, obstacles, agents"),
    (["-P", "agents=1.5"], r"agents='1.5': expected int"),
    (["-P", "atten_static=1,2"], r"expected tuple\[float, float, float\]"),
    (["-P", "mlaa=maybe"], "expected true or false"),
    (["-P", "agents"], "expects KEY=VALUE"),
    (["--agents", "3", "-P", "agents=4"], "already set by its own option"),
    (["--res", "64"], "expected WxH"),
    (["--camera-path", "0,1,2,3,0,0,0"], "camera_path: 1 keyframe"),
    (["--camera-path", "4,0,1,3,0,0,0;2,0,1,2,0,0,0"], "increasing frames"),
])
def test_cli_bad_params(argv, match):
    with pytest.raises(ValueError, match=match):
        _parse(["--out", "d", *argv])


def test_cli_error_exits_2_before_any_frame(tmp_path, capsys):
    from lightcuts.tools.cli import main

    out = tmp_path / "out"
    assert main(["animate", "--out", str(out), "-P", "t_min=0.1", "-P", "t_max=0.05"]) == 2
    assert capsys.readouterr().err.startswith("lightcuts: error: crowd: t_min = 0.1")
    assert not out.exists()
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0 and "animate" in capsys.readouterr().out


@pytest.mark.parametrize("bad", ["mesh", "xml", "region"])
def test_cli_bad_inputs_are_one_line_before_any_worker(tmp_path, capsys, bad):
    """A mesh that is not a mesh, an XML syntax error, a region that is not there: exit 2 and one
    line, from the parent, with parallel workers asked for (none is started: the run takes
    well under a Dask cluster's start-up)."""
    from lightcuts.tools.cli import main

    args = {"mesh": ["--agent-mesh", str(tmp_path / "agent.obj")],
            "xml": [str(tmp_path / "scene.xml")], "region": ["--region", "nowhere"]}[bad]
    (tmp_path / "agent.obj").write_text("this is not a mesh\n")
    (tmp_path / "scene.xml").write_text('<scene version="3.0.0"><shape type="sphere"></scene>')
    t = time.perf_counter()
    assert main(["animate", *args, "--out", str(tmp_path / "out"), "--workers", "2",
                 "--frames", "2"]) == 2
    err = capsys.readouterr().err
    assert time.perf_counter() - t < 5
    assert err.count("\n") == 1 and err.startswith("lightcuts: error: crowd: ")
    assert {"mesh": "agent.obj", "xml": "scene.xml", "region": "'nowhere'"}[bad] in err
