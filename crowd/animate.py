"""A whole crowd animation: every frame through the per-frame pipeline (thesis ch. 2: geometry,
direct light, VPLs, threshold map, indirect light, MLAA), then the frames to images and a video.

A frame is a pure function of the CrowdConfig and its number, so frames render in any order, in
any process, bit for bit alike; a run killed at any point resumes by rendering just the frames
whose EXR is missing (files are written atomically, crowd/output.py).

Serial (one worker) renders in this process. Parallel runs put one Dask task per frame on a
``LocalCluster`` of single-threaded worker processes, or on an existing cluster (``cluster=``
address). Each worker process loads the scene once (one cached FrameRenderer per config),
renders one frame at a time and writes the frame's files itself, so images never travel through
the scheduler and the write stage runs in parallel; hence the output folder must be one shared
folder with the same path on every worker (on a remote cluster: a shared file system), which is
checked before the first frame. A task whose worker dies is rescheduled by the scheduler (after
``distributed.scheduler.allowed-failures`` deaths, default 3, the run stops with RuntimeError and
the frames done are kept for a resume); ``retries`` re-runs a task that raised (a transient I/O
error on the shared folder). Dr.Jit threads per worker = cores of its host / workers on that
host, set before the worker's first scene load (Embree keeps the count it starts with).
"""
from __future__ import annotations

import collections
import contextlib
import functools
import json
import os
import secrets
import tempfile
import threading
import time
import warnings

import lightcuts  # noqa: F401  (configures LLVM and the variant before mitsuba, also on workers)
from tqdm import tqdm

from . import output
from .config import CrowdConfig
from .frame import FrameRenderer

#: re-runs of a frame task that raised (worker deaths are counted separately by the scheduler)
RETRIES = 1
#: seconds to wait for a worker to join an existing cluster
WORKER_WAIT_SECONDS = 60
#: the default local cluster: a worker per this many cores and per this many frames
CORES_PER_WORKER, FRAMES_PER_WORKER = 4, 8


def animate(config: CrowdConfig, out_dir: str, workers: int | None = None,
            cluster: str | None = None, resume: bool = False, progress: bool = True,
            renderer_factory=FrameRenderer) -> dict:
    """Renders frames 0..config.frames-1 into ``out_dir`` (frame_NNNN.exr/.png, frames.csv,
    frames.json, animation.mp4). ``workers``: processes of a local Dask cluster (None:
    :func:`default_workers`; 1: in this process); ``cluster``: address of an existing Dask scheduler instead.
    ``resume``: keep the complete frames of an earlier run with the same config and render the
    rest; without it a folder that holds frames is refused. Everything is validated before the
    first frame. ``renderer_factory(config)`` makes the object whose ``render(frame)`` returns a
    FrameResult (it must be picklable for Dask). Returns a summary: frames ``rendered`` and
    ``skipped`` (lists), ``seconds``, ``cluster_seconds`` (start-up), the output paths."""
    start = time.perf_counter()
    config = config.validate()
    workers = _check_workers(workers, cluster, config.frames)
    out_dir = _prepare_folder(out_dir)
    rows = _earlier_frames(out_dir, config, resume)
    todo = [f for f in range(config.frames) if f not in rows]
    summary = {"frames": config.frames, "rendered": todo, "skipped": sorted(rows),
               "workers": cluster or workers, "cluster_seconds": 0.0}
    # the bar starts once the scene / cluster is up, so that its ETA is the frames' alone
    bar = functools.partial(tqdm, total=config.frames, initial=len(rows), unit="frame",
                            disable=not progress)
    if todo and cluster is None and workers == 1:
        rows.update(_render_serial(config, out_dir, todo, renderer_factory, bar))
    elif todo:
        # in this process, before any worker starts: one line per bad input, no tracebacks
        _warn(getattr(renderer_factory, "check", lambda c: [])(config))
        new, summary["cluster_seconds"] = _render_dask(config, out_dir, todo, renderer_factory,
                                                       bar, workers, cluster)
        rows.update(new)
    output.remove_temporaries(out_dir)  # of workers killed mid-write
    summary["csv"], summary["json"] = output.write_stats(out_dir, list(rows.values()))
    summary["video"] = output.write_video(out_dir, config.fps, range(config.frames))
    summary["exr"] = [output.frame_path(out_dir, f, "exr") for f in range(config.frames)]
    summary["out_dir"] = out_dir
    summary["seconds"] = time.perf_counter() - start
    return summary


def default_workers(frames: int, cores: int | None = None) -> int:
    """Local worker processes when none are asked for: one per CORES_PER_WORKER cores and per
    FRAMES_PER_WORKER frames, serial (1) below two. A serial run already uses every core
    (Dr.Jit's threads); workers add a cluster start-up (≈ 8 s) and a scene load and kernel
    compilation each, which pays only with cores and frames to spare: on 2 cores, 8 frames at
    128², Dask with 2 workers took 49.6–100.2 s against serial 45.0–60.2 s (load 5–8,
    benchmarks/crowd_pipeline.py --sections parallel)."""
    cores = cores or os.cpu_count() or 1
    n = min(cores // CORES_PER_WORKER, frames // FRAMES_PER_WORKER)
    return n if n >= 2 else 1


def _check_workers(workers, cluster, frames: int) -> int | None:
    if cluster is not None:
        if workers is not None:
            raise ValueError(f"animate: give workers ({workers}) or cluster ({cluster!r}), "
                             "not both")
        return None
    if workers is None:
        return default_workers(frames)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"animate: workers = {workers!r} is invalid; allowed: an integer >= 1")
    return workers


def _prepare_folder(out_dir: str) -> str:
    path = os.path.abspath(out_dir)
    try:
        os.makedirs(path, exist_ok=True)
        with _probe(path):
            pass
    except OSError as e:
        raise ValueError(f"animate: output folder {out_dir!r} cannot be created or written "
                         f"({e.strerror or e})") from e
    return path


@contextlib.contextmanager
def _probe(folder: str):
    """A hidden empty file in ``folder`` (named like a temporary: a killed run's is removed)."""
    fd, path = tempfile.mkstemp(dir=folder, prefix=".probe" + output.TMP_MARK)
    os.close(fd)
    try:
        yield path
    finally:
        os.remove(path)


def _earlier_frames(out_dir: str, config: CrowdConfig, resume: bool) -> dict[int, dict]:
    """The stats rows of the complete frames to keep, checked to come from the same config (up
    to the number of frames: a frame does not depend on it, so a resume may extend a run)."""
    done = output.frame_files(out_dir, "exr")
    if not resume:
        if done or output.frame_files(out_dir, "png"):
            raise ValueError(f"animate: output folder {out_dir} already holds frames; continue "
                             "them with resume (--resume) or choose an empty folder")
        return {}
    output.remove_temporaries(out_dir)
    rows = {}
    for frame, path in sorted(done.items()):
        header = output.read_header(path)
        differ = _differences(header, config)
        if differ:
            raise ValueError(f"animate: cannot resume: {path} was rendered with other parameters ("
                             + ", ".join(differ) + "); use the same parameters or an empty folder")
        if frame < config.frames:
            rows[frame] = output.stats_row(header)
    return rows


#: config fields that a frame does not depend on
_FRAME_INDEPENDENT = ("frames",)


def _differences(header: dict, config: CrowdConfig) -> list[str]:
    """The parameters a frame file was rendered with that differ from ``config``'s."""
    want = json.loads(output.config_json(config))
    return [f"{k} = {header['config'].get(k)!r}, now {want[k]!r}" for k in sorted(want)
            if k not in _FRAME_INDEPENDENT and header["config"].get(k) != want[k]]


class CrowdWarning(UserWarning):
    """A crowd that renders, but probably not as meant (e.g. agents of a pixel or two)."""


def _warn(messages) -> None:
    for message in messages:
        warnings.warn(message, CrowdWarning, stacklevel=3)


def _render_serial(config, out_dir, todo, factory, bar) -> dict[int, dict]:
    renderer = factory(config)
    _warn(getattr(renderer, "warnings", ()))
    rows = {}
    with bar() as progress:
        for frame in todo:
            rows[frame] = _render_frame(renderer, config, out_dir, frame)
            progress.update()
    return rows


def _render_frame(renderer, config, out_dir, frame) -> dict:
    result = renderer.render(frame)
    if result.frame != frame:
        raise RuntimeError(f"animate: the renderer returned frame {result.frame} for frame {frame}")
    t = time.perf_counter()
    output.write_frame(out_dir, result, config)
    return {"frame": frame, **result.stats, "write": time.perf_counter() - t,
            "worker": output.worker_id()}


def _render_dask(config, out_dir, todo, factory, bar, workers, cluster):
    from distributed import Client, LocalCluster, as_completed

    t = time.perf_counter()
    with contextlib.ExitStack() as stack:
        if cluster is None:
            local = stack.enter_context(LocalCluster(n_workers=workers, threads_per_worker=1,
                                                     processes=True, dashboard_address=None))
            client = stack.enter_context(Client(local))
        else:
            client = stack.enter_context(_connect(Client, cluster))
        started = time.perf_counter() - t
        _check_shared_folder(client, out_dir)
        threads = _threads_by_host(client)
        run = secrets.token_hex(4)
        futures = {client.submit(_frame_task, factory, config, out_dir, frame, threads,
                                 key=f"crowd-frame-{frame:04d}-{run}", retries=RETRIES,
                                 pure=False): frame
                   for frame in todo}
        rows = {}
        with bar() as progress:
            for future in as_completed(futures):
                rows[futures[future]] = _task_result(future, futures[future])
                progress.update()
    return rows, started


def _connect(Client, address: str):
    try:
        client = Client(address)
    except OSError as e:
        raise RuntimeError(f"animate: cannot connect to Dask scheduler {address!r} ({e})") from e
    try:
        client.wait_for_workers(1, timeout=WORKER_WAIT_SECONDS)
    except TimeoutError as e:
        client.close()
        raise RuntimeError(f"animate: no worker joined Dask scheduler {address!r} in "
                           f"{WORKER_WAIT_SECONDS} s") from e
    return client


def _check_shared_folder(client, out_dir: str) -> None:
    with _probe(out_dir) as probe:
        seen = client.run(os.path.exists, probe)
    missing = sorted(address for address, ok in seen.items() if not ok)
    if missing:
        raise ValueError(f"animate: output folder {out_dir} is not visible from Dask worker(s) "
                         f"{', '.join(missing)}; workers write the frames, so it must be a "
                         "shared folder with the same path on every worker")


def _threads_by_host(client) -> dict[str, int]:
    from distributed.comm import get_address_host

    cores = {get_address_host(a): c for a, c in client.run(os.cpu_count).items()}
    per_host = collections.Counter(get_address_host(a) for a in client.scheduler_info()["workers"])
    return {host: max(1, c // per_host[host]) for host, c in cores.items()}


def _task_result(future, frame: int) -> dict:
    from distributed import KilledWorker

    try:
        return future.result()
    except KilledWorker as e:
        raise RuntimeError(f"animate: frame {frame} failed: {e}; the complete frames are kept, "
                           "rerun with resume to render the rest") from e


# --- on the worker ---------------------------------------------------------------------------

_LOCK = threading.Lock()
_RENDERER: dict = {}


def _frame_task(factory, config: CrowdConfig, out_dir: str, frame: int,
                threads_by_host: dict[str, int]) -> dict:
    # A task re-run after its worker died may find its frame complete (the worker died after
    # writing it, before the scheduler heard back): the file's own row, naming its writer.
    done = _complete_frame(out_dir, frame, config)
    if done is not None:
        return done
    # one loaded scene per process: frames of one worker render one after another
    with _LOCK:
        return _render_frame(_worker_renderer(factory, config, threads_by_host), config,
                             out_dir, frame)


def _complete_frame(out_dir: str, frame: int, config: CrowdConfig) -> dict | None:
    path = output.frame_path(out_dir, frame, "exr")
    if not os.path.exists(path):
        return None
    try:
        header = output.read_header(path)
    except ValueError:  # unreadable: rendered again, and replaced atomically
        return None
    return None if _differences(header, config) else output.stats_row(header)


def _worker_renderer(factory, config: CrowdConfig, threads_by_host: dict[str, int]):
    key = (factory, config)
    if key not in _RENDERER:
        import drjit as dr
        from distributed import get_worker
        from distributed.comm import get_address_host

        # a worker that joined later, on a host not counted, gets one thread
        dr.set_thread_count(threads_by_host.get(get_address_host(get_worker().address), 1))
        _RENDERER.clear()
        _RENDERER[key] = factory(config)
    return _RENDERER[key]
