import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parent))

import lightcuts  # noqa: E402,F401  (sets up LLVM and the variant before any test imports mitsuba)

REPO = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def repo():
    return REPO
