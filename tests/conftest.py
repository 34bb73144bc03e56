import gc
import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parent))

import lightcuts  # noqa: E402,F401  (sets up LLVM and the variant before any test imports mitsuba)

REPO = pathlib.Path(__file__).resolve().parents[1]

#: Objects allocated since the last collection above which a test's end collects.
_COLLECT_AFTER = 20000


@pytest.fixture(autouse=True)
def _collect_between_tests():
    """Garbage is collected between tests, never inside one: the suite leaves cyclic garbage
    of earlier scenes (tracebacks of refused loads, closures), and a collection that frees
    their device memory while Dr.Jit records a frozen function aborts the process
    (``enqueue_host_func(): this function cannot be recorded``; see
    ``plugins/light_tree_path.no_collection``). Collected at a test's end once enough was
    allocated, as Python's own threshold would."""
    gc.disable()
    yield
    if gc.get_count()[0] > _COLLECT_AFTER:
        gc.collect()


@pytest.fixture(scope="session")
def repo():
    return REPO


@pytest.fixture(scope="session")
def linear_reference():
    """``get(name, res, spp=1, **params)``: the ``linear`` integrator's image (numpy,
    read-only, all channels) of ``scenes/name`` at ``res``² and ``spp``, with the integrator
    parameters ``params``, rendered once per session: several tests, in several files, compare
    against the same reference. Only the image is kept, not the scene."""
    import numpy as np

    cache = {}

    def get(name, res, spp=1, **params):
        key = (name, res, spp, tuple(sorted(params.items())))
        if key not in cache:
            scene = lightcuts.load_file(str(REPO / "scenes" / name), res=res, spp=spp)
            integrator = lightcuts.load_dict({"type": "linear", **params})
            img = np.array(lightcuts.render(scene, integrator=integrator))
            img.setflags(write=False)
            cache[key] = img
        return cache[key]
    return get
