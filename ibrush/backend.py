"""Starting Mitsuba 3 / Dr.Jit with the LLVM backend, once per process.

Dr.Jit 1.5 aborts the whole process (``LLVM ERROR: Cannot select ... fminimum``) when the
only LLVM it finds is version 15, and refuses LLVM 14. We therefore look for a usable
``libLLVM`` *before* importing Dr.Jit (MITSUBA.md §0): an explicit ``DRJIT_LIBLLVM_PATH``
wins, else the newest ``libLLVM.so.<major>`` with major >= 16 under the system library
folders is preloaded. If there is none, :func:`mitsuba` raises an :class:`IbrushError` with
the fix (``apt-get install libllvm19``) instead of letting Dr.Jit crash.
"""
from __future__ import annotations

import ctypes
import glob
import os
import re
import threading

from .errors import IbrushError

VARIANT = "llvm_ad_rgb"
_LIB_DIRS = ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib", "/usr/local/lib")
_FIX = "install Debian's libllvm19 (`apt-get install libllvm19`, which `make demo`/`make test` do)"
_lock = threading.Lock()
_mi = None


def _llvm_major(path: str) -> int | None:
    m = re.search(r"libLLVM[-.]?(?:so\.)?(\d+)", os.path.basename(path))
    return int(m.group(1)) if m else None


def find_libllvm() -> str | None:
    """Path of the newest libLLVM (major >= 16) on this machine, or None."""
    best, best_major = None, -1
    for d in _LIB_DIRS:
        for p in glob.glob(os.path.join(d, "libLLVM*.so*")):
            major = _llvm_major(p)
            if major is not None and major >= 16 and major > best_major:
                best, best_major = p, major
    return best


def mitsuba():
    """The ``mitsuba`` module with the ``llvm_ad_rgb`` variant set (thread-safe, cached)."""
    global _mi
    if _mi is not None:
        return _mi
    with _lock:
        if _mi is not None:
            return _mi
        explicit = os.environ.get("DRJIT_LIBLLVM_PATH")
        if explicit:
            if not os.path.exists(explicit):
                raise IbrushError(f"DRJIT_LIBLLVM_PATH={explicit} does not exist; unset it or {_FIX}")
        else:
            lib = find_libllvm()
            if lib is None:
                raise IbrushError(f"Dr.Jit's LLVM backend needs LLVM 16 or newer and none was found; {_FIX}")
            try:
                ctypes.CDLL(lib, mode=ctypes.RTLD_GLOBAL)  # found first by drjit (MITSUBA.md §0a)
            except OSError as exc:
                raise IbrushError(f"could not load {lib} ({exc}); {_FIX}") from None
        try:
            import drjit  # noqa: F401
            import mitsuba as mi

            mi.set_variant(VARIANT)
        except (ImportError, AttributeError, RuntimeError) as exc:
            raise IbrushError(f"Mitsuba's {VARIANT} variant could not start ({exc}); {_FIX}") from None
        _mi = mi
        return mi


def drjit():
    """The ``drjit`` module, after :func:`mitsuba` has started the LLVM backend."""
    mitsuba()
    import drjit as dr

    return dr
