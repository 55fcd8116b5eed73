"""Starting Mitsuba 3 / Dr.Jit once per process, on the variant ``IBRUSH_VARIANT`` chooses.

``IBRUSH_VARIANT`` (read once, at the first :func:`mitsuba` call) is ``llvm_ad_rgb`` (the default:
CPU, Dr.Jit's LLVM backend) or ``cuda_ad_rgb`` (an NVIDIA GPU through Dr.Jit's CUDA backend). Every
Mitsuba use in ibrush goes through :func:`mitsuba`, so references, ray casting (visibility, stroke
picking) and the MERL plugin all run on the chosen variant. Asking for ``cuda_ad_rgb`` on a machine
without a usable CUDA GPU is an :class:`IbrushError` saying so, never a silent fall-back to the CPU.

LLVM:

Dr.Jit 1.5 aborts the whole process (``LLVM ERROR: Cannot select ... fminimum``) when the
only LLVM it finds is version 15, and refuses LLVM 14. We therefore look for a usable
``libLLVM`` *before* importing Dr.Jit: an explicit ``DRJIT_LIBLLVM_PATH``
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
from .threads import in_background

VARIANT = "llvm_ad_rgb"          # the default variant
VARIANTS = ("llvm_ad_rgb", "cuda_ad_rgb")
ENV_VAR = "IBRUSH_VARIANT"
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


def requested_variant() -> str:
    """The variant ``IBRUSH_VARIANT`` asks for (default ``llvm_ad_rgb``); an unknown name is an error."""
    v = os.environ.get(ENV_VAR, "").strip() or VARIANT
    if v not in VARIANTS:
        raise IbrushError(f"{ENV_VAR}={v!r} is not a supported Mitsuba variant (use one of {', '.join(VARIANTS)})")
    return v


def _preload_llvm() -> None:
    explicit = os.environ.get("DRJIT_LIBLLVM_PATH")
    if explicit:
        if not os.path.exists(explicit):
            raise IbrushError(f"DRJIT_LIBLLVM_PATH={explicit} does not exist; unset it or {_FIX}")
    else:
        lib = find_libllvm()
        if lib is None:
            raise IbrushError(f"Dr.Jit's LLVM backend needs LLVM 16 or newer and none was found; {_FIX}")
        try:
            ctypes.CDLL(lib, mode=ctypes.RTLD_GLOBAL)  # a library already loaded is the one Dr.Jit finds first
        except OSError as exc:
            raise IbrushError(f"could not load {lib} ({exc}); {_FIX}") from None


def _check_cuda() -> None:
    import drjit as dr

    try:
        ok = bool(dr.has_backend(dr.JitBackend.CUDA))
    except Exception:  # noqa: BLE001 - any failure to query means no usable backend
        ok = False
    if not ok:
        raise IbrushError(f"{ENV_VAR}=cuda_ad_rgb needs an NVIDIA GPU with a working CUDA driver, and Dr.Jit found "
                          f"none on this machine; unset {ENV_VAR} (or set it to llvm_ad_rgb) to run on the CPU")


def mitsuba():
    """The ``mitsuba`` module with the variant of :func:`requested_variant` set (thread-safe, cached)."""
    global _mi
    if _mi is not None:
        return _mi
    with _lock:
        if _mi is not None:
            return _mi
        variant = requested_variant()
        if variant.startswith("llvm"):
            _preload_llvm()
        try:
            import drjit  # noqa: F401
            import mitsuba as mi

            if variant.startswith("cuda"):
                _check_cuda()
            mi.set_variant(variant)
        except (ImportError, AttributeError, RuntimeError) as exc:
            fix = _FIX if variant.startswith("llvm") else f"unset {ENV_VAR} to run on the CPU"
            raise IbrushError(f"Mitsuba's {variant} variant could not start ({exc}); {fix}") from None
        _mi = mi
        return mi


def start_in_background() -> threading.Thread | None:
    """Start Mitsuba (:func:`mitsuba`) in a thread of its own, so that work which needs no Mitsuba (a scene's stored
    arrays read, its visibility filtered: numpy, which releases the GIL) overlaps its start-up (the LLVM
    library's load, Mitsuba's Python integrators: about 0.4-0.6 s on the 2-core machine); returns the thread,
    or ``None`` when Mitsuba has started already. A failure there is left for the next :func:`mitsuba` call to
    raise, where it is asked for."""
    if _mi is not None:
        return None
    return in_background(mitsuba, name="mitsuba start")


def variant() -> str:
    """The Mitsuba variant in use (starts Mitsuba if needed)."""
    return mitsuba().variant()


def drjit():
    """The ``drjit`` module, after :func:`mitsuba` has started the chosen backend."""
    mitsuba()
    import drjit as dr

    return dr
