"""Finding a shared libLLVM that Dr.Jit's CPU backend can use.

Dr.Jit loads libLLVM when an ``llvm_*`` variant is first set. LLVM 14 is refused and LLVM 15
aborts the whole process on the first float min/max (an uncatchable "Cannot select: fminimum"),
so the library must be chosen *before* Mitsuba is imported: we pick the newest LLVM >= 16 on
the system and point ``DRJIT_LIBLLVM_PATH`` at it, unless the user already set that variable.
"""
from __future__ import annotations

import glob
import os
import re

MIN_VERSION = 16

_SEARCH_DIRS = (
    "/usr/lib/x86_64-linux-gnu",
    "/usr/lib/aarch64-linux-gnu",
    "/usr/lib64",
    "/usr/lib",
    "/usr/local/lib",
    "/opt/homebrew/opt/llvm/lib",
    "/usr/local/opt/llvm/lib",
)

INSTALL_HINT = (
    "Dr.Jit's CPU backend needs a shared libLLVM >= 16 (14 is refused, 15 crashes the "
    "process). On Debian/Ubuntu install it with:  apt-get install libllvm19   "
    "(or point DRJIT_LIBLLVM_PATH at a libLLVM.so of version >= 16)."
)


def _version(path: str) -> int | None:
    name = os.path.basename(path)
    m = re.match(r"libLLVM-?(\d+)", name) or re.match(r"libLLVM\.(?:so|dylib)\.(\d+)", name)
    if m:
        return int(m.group(1))
    m = re.search(r"llvm-(\d+)", path)
    return int(m.group(1)) if m else None


def candidates() -> list[tuple[int, str]]:
    """All libLLVM files found, as (major version, path), newest first."""
    found = {}
    patterns = [os.path.join(d, "libLLVM*.so*") for d in _SEARCH_DIRS]
    patterns += [os.path.join(d, "libLLVM*.dylib") for d in _SEARCH_DIRS]
    patterns += ["/usr/lib/llvm-*/lib/libLLVM*.so*"]
    for pattern in patterns:
        for path in glob.glob(pattern):
            v = _version(path)
            if v is not None and os.path.isfile(path):
                found.setdefault(os.path.realpath(path), (v, path))
    return sorted(found.values(), key=lambda vp: (-vp[0], vp[1]))


def configure() -> str | None:
    """Sets DRJIT_LIBLLVM_PATH to the newest usable libLLVM unless already set.

    Returns the path in use, or raises RuntimeError with the install instructions when no
    usable library exists."""
    if os.environ.get("DRJIT_LIBLLVM_PATH"):
        return os.environ["DRJIT_LIBLLVM_PATH"]
    usable = [p for v, p in candidates() if v >= MIN_VERSION]
    if not usable:
        seen = ", ".join(f"{os.path.basename(p)} ({v})" for v, p in candidates()) or "none"
        raise RuntimeError(f"No usable LLVM found (found: {seen}). {INSTALL_HINT}")
    os.environ["DRJIT_LIBLLVM_PATH"] = usable[0]
    return usable[0]
