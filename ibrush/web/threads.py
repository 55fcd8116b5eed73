"""Limit the BLAS thread pools of the server process (best effort, Linux).

The interactive loop is made of many small matrix products (the solve's normal equations, a
lighting change ``T' L``, the preview's lobe sum); with OpenBLAS's threads on a small, shared
machine those cost several times more than on one thread (measured on the 2-core development
machine: a radiance frame 43 ms with the default pool, 7 ms with one thread). ``ibrush serve``
calls :func:`limit_blas_threads` with ``--blas-threads`` (default 1).
"""
from __future__ import annotations

import ctypes
import os

_SETTERS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads", "openblas_set_num_threads64_",
            "openblas_set_num_threads")


def limit_blas_threads(n: int) -> list[str]:
    """Set every loaded OpenBLAS to ``n`` threads; returns the libraries changed."""
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(n)
    try:
        import scipy.linalg  # noqa: F401  (loads scipy's own OpenBLAS)
        import numpy  # noqa: F401
    except ImportError:
        pass
    changed = []
    try:
        with open("/proc/self/maps") as fh:
            libs = sorted({ln.split()[-1] for ln in fh if "openblas" in ln.lower() and ln.rstrip().endswith(".so")
                           or ("openblas" in ln.lower() and ".so" in ln.split()[-1])})
    except OSError:
        return changed
    for path in libs:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in _SETTERS:
            fn = getattr(lib, name, None)
            if fn is not None:
                fn(ctypes.c_int(n))
                changed.append(path)
                break
    return changed
