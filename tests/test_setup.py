"""Set-up: LLVM discovery, plugin registration, packaging."""
import os
import subprocess
import sys

import mitsuba as mi
import pytest

import lightcuts
from lightcuts import _llvm


def fake_llvm(tmp_path, names):
    for n in names:
        (tmp_path / n).write_bytes(b"")
    return [str(tmp_path)]


def test_newest_usable_llvm_is_chosen(tmp_path, monkeypatch):
    monkeypatch.setattr(_llvm, "_SEARCH_DIRS", fake_llvm(tmp_path, [
        "libLLVM-14.so.1", "libLLVM-15.so", "libLLVM-17.so", "libLLVM.so.19.1"]))
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    monkeypatch.setattr(_llvm.glob, "glob", _only_under(tmp_path, _llvm.glob.glob))
    assert _llvm.configure() == str(tmp_path / "libLLVM.so.19.1")
    assert os.environ["DRJIT_LIBLLVM_PATH"] == str(tmp_path / "libLLVM.so.19.1")


def test_only_old_llvm_gives_install_instructions(tmp_path, monkeypatch):
    monkeypatch.setattr(_llvm, "_SEARCH_DIRS", fake_llvm(tmp_path, ["libLLVM-14.so.1",
                                                                     "libLLVM-15.so"]))
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    monkeypatch.setattr(_llvm.glob, "glob", _only_under(tmp_path, _llvm.glob.glob))
    with pytest.raises(RuntimeError, match="apt-get install libllvm19"):
        _llvm.configure()


def test_user_setting_is_respected(monkeypatch):
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", "/somewhere/libLLVM.so")
    assert _llvm.configure() == "/somewhere/libLLVM.so"


def _only_under(root, real_glob):
    return lambda pattern: real_glob(pattern) if pattern.startswith(str(root)) else []


def test_plugins_are_registered_in_the_selected_variant():
    """Every plugin of the registry loads by name, from a dict and from XML, as a subclass of
    the *current* variant's Mitsuba base class (register() rebinds the classes per variant)."""
    from lightcuts import plugins

    for name in plugins.INTEGRATORS:
        obj = mi.load_dict({"type": name})
        assert isinstance(obj, mi.SamplingIntegrator), name
        assert obj.PLUGIN == name
        xml = f'<scene version="3.0.0"><integrator type="{name}"/></scene>'
        assert mi.load_string(xml).integrator().PLUGIN == name
    for name in plugins.BSDFS:
        assert isinstance(mi.load_dict({"type": name}), mi.BSDF), name
    assert type(mi.load_dict({"type": "lightcuts"})).__name__ == "LightcutsIntegrator"


def test_no_top_level_plugins_module(tmp_path):
    """The plugins ship as lightcuts.plugins; nothing named `plugins` lands in site-packages."""
    code = ("import importlib.util, lightcuts.plugins as p; "
            "print(importlib.util.find_spec('plugins') is None, p.__name__)")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                         text=True, check=True).stdout.split()
    assert out == ["True", "lightcuts.plugins"]


@pytest.fixture
def variant_calls(monkeypatch):
    """set_variant() with Mitsuba's own set_variant and the plugin registration recorded
    instead of done (switching variants in this process would reload every plugin)."""
    calls = []
    monkeypatch.setattr(mi, "set_variant", lambda name: calls.append(("set", name)))
    from lightcuts import plugins
    monkeypatch.setattr(plugins, "register", lambda: calls.append(("register", mi.variant())))
    monkeypatch.delenv("LIGHTCUTS_VARIANT", raising=False)
    return calls


def test_variant_selection_order(variant_calls, monkeypatch):
    """The module doc's order: an explicit name, else $LIGHTCUTS_VARIANT, else the variant
    already set, else llvm_ad_rgb; Mitsuba's variant is switched only when it differs, and the
    plugins are registered every time."""
    current = mi.variant()
    other = "llvm_ad_mono" if current != "llvm_ad_mono" else "llvm_ad_rgb"
    assert lightcuts.set_variant() == current  # nothing asked for: keep the variant set
    assert variant_calls == [("register", current)]
    variant_calls.clear()
    monkeypatch.setenv("LIGHTCUTS_VARIANT", other)
    assert lightcuts.set_variant() == other  # the environment beats the variant set
    assert lightcuts.set_variant("cuda_ad_rgb") == "cuda_ad_rgb"  # an explicit name beats both
    assert variant_calls == [("set", other), ("register", current),
                             ("set", "cuda_ad_rgb"), ("register", current)]
    monkeypatch.delenv("LIGHTCUTS_VARIANT")
    monkeypatch.setattr(mi, "variant", lambda: None)  # no variant set yet
    assert lightcuts.set_variant() == lightcuts.DEFAULT_VARIANT == "llvm_ad_rgb"


@pytest.mark.parametrize("how", ["argument", "environment"])
def test_scalar_variants_are_refused(variant_calls, monkeypatch, how):
    if how == "environment":
        monkeypatch.setenv("LIGHTCUTS_VARIANT", "scalar_rgb")
    with pytest.raises(ValueError, match="JIT variant"):
        lightcuts.set_variant("scalar_spectral" if how == "argument" else None)
    assert variant_calls == []  # refused before Mitsuba or the registry is touched
    assert mi.variant().startswith(("llvm_", "cuda_"))


def _lc_have_llvm(search_dir):
    """``./lc``'s have_llvm() shell function, run with its library globs pointed at
    ``search_dir``: its exit status (0: a usable libLLVM found)."""
    import pathlib
    import re

    text = (pathlib.Path(__file__).resolve().parents[1] / "lc").read_text()
    func = re.search(r"^have_llvm\(\) \{\n.*?^\}\n", text, re.M | re.S).group(0)
    func, n = re.subn(r"for f in [^;]*; do", f'for f in "{search_dir}"/libLLVM*.so*; do', func,
                      flags=re.S)
    assert n == 1, "lc's have_llvm() no longer loops over library globs"
    return subprocess.run(["bash", "-c", func + "have_llvm"]).returncode


@pytest.mark.parametrize("names, usable", [
    (["libLLVM-14.so.1", "libLLVM-15.so"], False),
    (["libLLVM-15.so", "libLLVM-17.so"], True),
    (["libLLVM.so.19.1"], True),
    (["libLLVM.so.15"], False),
    ([], False),
])
def test_lc_llvm_detection_agrees_with_the_package(tmp_path, monkeypatch, names, usable):
    """./lc installs libllvm19 when its have_llvm() finds no libLLVM >= 16; it must judge the
    same files as lightcuts._llvm does (15 would crash Dr.Jit, 14 is refused)."""
    fake_llvm(tmp_path, names)
    assert (_lc_have_llvm(tmp_path) == 0) == usable
    monkeypatch.setattr(_llvm, "_SEARCH_DIRS", [str(tmp_path)])
    monkeypatch.setattr(_llvm.glob, "glob", _only_under(tmp_path, _llvm.glob.glob))
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    if usable:
        assert _llvm.configure().startswith(str(tmp_path))
    else:
        with pytest.raises(RuntimeError, match="libllvm19"):
            _llvm.configure()
