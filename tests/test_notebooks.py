"""Every notebook executes without error (so they cannot rot), at smoke-test sizes: the test
runs each notebook's own cells with its size constants swapped for smaller ones (``SMALLER``),
as a reader who turns them down would. What the cells compute, plot and assert is unchanged;
only the images are smaller, the light sets and sample counts lower and the animation as
short as a flicker measurement allows (two frames: one frame-to-frame change)."""
import pathlib

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((pathlib.Path(__file__).parents[1] / "notebooks").glob("*.ipynb"))
#: per notebook: (the text in its cells, what the test runs instead); each text must occur
#: exactly once, so that an edit of the notebook that drops or repeats it fails here loudly
#: instead of silently running at full size.
SMALLER = {
    "crowd.ipynb": [("RES, FRAMES, AGENTS = 48, 4, 24", "RES, FRAMES, AGENTS = 16, 2, 8"),
                    ("vpls=1500", "vpls=200"), ("area_samples=1024", "area_samples=256")],
    "error_vs_time.ipynb": [("defines={'res': 24, 'spp': 4}", "defines={'res': 8, 'spp': 2}"),
                            ("vpls=2000", "vpls=200"), ("lights=4096", "lights=256"),
                            ("ref_spp=512", "ref_spp=64")],
}


def test_every_notebook_has_smoke_sizes():
    assert sorted(SMALLER) == [p.name for p in NOTEBOOKS]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_runs(path):
    nb = nbformat.read(path, as_version=4)
    for old, new in SMALLER.get(path.name, []):
        hits = [c for c in nb.cells if c.cell_type == "code" and old in c.source]
        assert len(hits) == 1 and hits[0].source.count(old) == 1, \
            f"{path.name}: {old!r} occurs {sum(c.source.count(old) for c in hits)} times"
        hits[0].source = hits[0].source.replace(old, new)
    NotebookClient(nb, timeout=300, kernel_name="python3",
                   resources={"metadata": {"path": str(path.parent)}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors
