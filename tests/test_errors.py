"""An error raised inside a plugin's render reaches a user of a bare ``mi.render`` as its first
line (lightcuts/errors.py), in a script and in Jupyter, although Mitsuba re-raises it as
drjit's generic "error while performing a custom differentiable operation"."""
import logging
import pathlib
import subprocess
import sys
import textwrap

import mitsuba as mi
import pytest

import lightcuts
from lightcuts import errors
from scenes import perspective, point_light, scene

REPO = pathlib.Path(__file__).resolve().parents[1]
PROBLEM = "emitter DirectionalArea[0] (Mitsuba class DirectionalArea) is not supported by lightcuts"

# A user's script: a directional area light, which no lightcuts integrator supports.
SCRIPT = textwrap.dedent("""\
    import sys
    sys.path.insert(0, {tests!r})
    import lightcuts
    import mitsuba as mi
    from scenes import perspective, point_light, scene

    d = scene({{"type": "{integrator}"}}, perspective(8), light=point_light(),
              lamp={{"type": "rectangle", "emitter": {{"type": "directionalarea"}}}})
    mi.render(mi.load_dict(d))
""")


def _script(integrator):
    return SCRIPT.format(tests=str(REPO / "tests"), integrator=integrator)


def _projector_scene():
    """The script's scene, in this process."""
    return mi.load_dict(scene({"type": "linear"}, perspective(8), light=point_light(),
                              lamp={"type": "rectangle",
                                    "emitter": {"type": "directionalarea"}}))


def test_a_scripts_first_line_of_stderr_names_the_problem(tmp_path):
    path = tmp_path / "user_script.py"
    path.write_text(_script("linear"))
    run = subprocess.run([sys.executable, str(path)], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 1
    lines = run.stderr.splitlines()
    assert lines[0] == f"linear: ValueError: {PROBLEM}; supported: point, spot, projector, " \
                       "directional, area, envmap, constant"
    assert lines[1] == "Traceback (most recent call last):"
    # what Mitsuba prints last is still its wrapper: the log line is what says what is wrong
    assert "custom differentiable operation" in lines[-1] and PROBLEM not in lines[-1]


def test_jupyter_shows_the_problem_above_the_traceback():
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(_script("lightcuts"))])
    with pytest.raises(nbclient.exceptions.CellExecutionError):
        nbclient.NotebookClient(nb, timeout=120, kernel_name="python3").execute()
    outputs = nb.cells[0].outputs
    kinds = [(o.output_type, o.get("name")) for o in outputs]
    assert kinds == [("stream", "stderr"), ("error", None)]
    assert outputs[0].text.startswith(f"lightcuts: ValueError: {PROBLEM}")
    assert outputs[1].ename == "RuntimeError"
    # the decorator's own frame is hidden from IPython's traceback
    assert not any("errors.py" in line for line in outputs[1].traceback)


def test_bare_mi_render_logs_once(caplog):
    scene = _projector_scene()
    with caplog.at_level(logging.ERROR, logger="lightcuts"):
        with pytest.raises(RuntimeError, match="custom differentiable") as e:
            mi.render(scene)
    assert isinstance(e.value.__cause__, ValueError)
    assert [r.getMessage() for r in caplog.records] == [
        f"linear: ValueError: {e.value.__cause__}"]


def test_lightcuts_render_raises_the_plugins_error_without_logging_it(caplog):
    scene = _projector_scene()
    with caplog.at_level(logging.ERROR, logger="lightcuts"):
        with pytest.raises(ValueError, match=r"DirectionalArea\[0\]"):
            lightcuts.render(scene)
    assert not caplog.records


def test_nested_reported_renders_log_once_and_drop_a_repeated_plugin_name(caplog):
    class Base:
        PLUGIN = "lightcuts"

        @errors.reported
        def render(self):
            raise ValueError("lightcuts: threshold_map is 4x4 but the film is 8x8")

    class Derived(Base):
        @errors.reported
        def render(self):
            return super().render()

    with caplog.at_level(logging.ERROR, logger="lightcuts"):
        with pytest.raises(ValueError, match="4x4"):
            Derived().render()
    assert [r.getMessage() for r in caplog.records] == [
        "lightcuts: ValueError: threshold_map is 4x4 but the film is 8x8"]
