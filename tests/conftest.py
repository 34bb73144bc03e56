import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parent))

import lightcuts  # noqa: E402,F401  (sets up LLVM and the variant before any test imports mitsuba)

REPO = pathlib.Path(__file__).resolve().parents[1]


def pytest_collection_finish(session):
    """Starts the benchmark scripts' batch (test_scripts.py) as soon as the tests are known, if
    any of them will run: it works on the second core while the other files' tests run."""
    if any(item.path.name == "test_scripts.py" for item in session.items):
        import tempfile

        import test_scripts
        session.config.script_batch_dir = tempfile.TemporaryDirectory(prefix="lc-scripts-")
        session.config.script_batch = test_scripts.Batch(
            pathlib.Path(session.config.script_batch_dir.name))


def pytest_sessionfinish(session):
    batch = getattr(session.config, "script_batch", None)
    if batch is not None:
        batch.stop()
        session.config.script_batch_dir.cleanup()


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
