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


def test_plugins_are_registered():
    assert type(mi.load_dict({"type": "linear"})).__name__ == "LinearIntegrator"
    assert type(mi.load_dict({"type": "lightcuts"})).__name__ == "LightcutsIntegrator"
    xml = '<scene version="3.0.0"><integrator type="lightcuts"/></scene>'
    assert mi.load_string(xml).integrator().PLUGIN == "lightcuts"


def test_no_top_level_plugins_module(tmp_path):
    """The plugins ship as lightcuts.plugins; nothing named `plugins` lands in site-packages."""
    code = ("import importlib.util, lightcuts.plugins as p; "
            "print(importlib.util.find_spec('plugins') is None, p.__name__)")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                         text=True, check=True).stdout.split()
    assert out == ["True", "lightcuts.plugins"]


def test_variant_is_a_jit_variant():
    assert mi.variant().startswith(("llvm_", "cuda_"))
    with pytest.raises(ValueError, match="JIT variant"):
        lightcuts.set_variant("scalar_rgb")
