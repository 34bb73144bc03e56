"""Memory budgeting: refuse or shrink work that would not fit, instead of being killed by the
operating system (issue "Numerical stability …", resource extremes).

The costs are measured figures on this code (``benchmarks/extreme.py`` prints them): the light
set and its trees take about ``BYTES_PER_LIGHT`` of host memory per light at their peak (tree
construction temporaries included), and a render batch about ``BYTES_PER_SAMPLE`` per camera
sample (the evaluated per-lane state between kernels); the per-lane cut heap lives in local
memory on the thread stacks and does not grow with the batch.
"""
from __future__ import annotations

import os

BYTES_PER_LIGHT = 1200
BYTES_PER_SAMPLE = 256
#: fraction of the available memory one render may plan to use
BUDGET = 0.5


def available_bytes() -> int:
    """MemAvailable on Linux, else physical memory (an upper estimate)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 1 << 62


def check_lights(n_lights: int, what: str) -> None:
    need = n_lights * BYTES_PER_LIGHT
    avail = available_bytes()
    if need > BUDGET * avail:
        raise MemoryError(f"{what}: {n_lights:,} lights need about {need / 2**30:.1f} GiB for "
                          f"the light set and its trees, but only {avail / 2**30:.1f} GiB are "
                          "available; lower area_samples / env_samples / vpls")


def fit_batch(batch: int, spp: int) -> int:
    """The largest batch (samples) ≤ ``batch`` that fits the budget (at least one pixel)."""
    avail = available_bytes()
    fit = int(BUDGET * avail // BYTES_PER_SAMPLE)
    if fit < spp:
        raise MemoryError(f"one pixel ({spp} samples) needs {spp * BYTES_PER_SAMPLE:,} bytes "
                          f"but only {avail:,} bytes are available")
    return min(batch, fit)
