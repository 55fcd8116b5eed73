"""BLAS threads: the process's one threadpoolctl controller and the rule for how many threads each part uses.

ibrush's interactive loop is made of many small matrix products (a solve's normal equations and
factorisations, a lighting change ``T' L``, the preview's lobe sum); on a small shared machine
OpenBLAS's thread pool makes those several times slower, not faster (measured on the 2-core
development machine: a radiance frame 43 ms with the default pool, 7 ms on one thread; the solver's
``n_l``-sized products 10-30 times slower at load 9). The rule:

* the web server limits the whole process to :data:`SERVER_BLAS_THREADS` (``ibrush serve
  --blas-threads``, :func:`limit_blas_threads`);
* the solver runs its small dense algebra on :data:`SOLVER_BLAS_THREADS` (:func:`blas_threads`
  around a solve), and the display's products on :data:`DISPLAY_BLAS_THREADS`;
* only the large rank-``m`` Gram products of the normal equations may take a second thread, and only
  when one is free: :func:`idle_cores`.

:func:`in_background` runs a cache's warm-up in a thread of its own (Mitsuba's start, the painting's
ray-casting scene), ahead of its use.

Every limit goes through :func:`controller` (one :class:`threadpoolctl.ThreadpoolController` per
process, made once: ``threadpool_limits`` makes a new one per call, about 5 ms with Mitsuba loaded,
``controller().limit`` about 20 us).
"""
from __future__ import annotations

import os
import threading

from threadpoolctl import ThreadpoolController

#: BLAS threads of the web server process (the default of ``ibrush serve --blas-threads``)
SERVER_BLAS_THREADS = 1
#: BLAS threads of the solver's small dense algebra (``Solver(blas_threads=...)``'s default)
SOLVER_BLAS_THREADS = 1
#: BLAS threads of the display's per-view products (transfer samples, ``T'``, the radiance)
DISPLAY_BLAS_THREADS = 1

_controller = None
_lock = threading.Lock()


def in_background(fn, *args, name: str | None = None) -> threading.Thread:
    """``fn(*args)`` in a thread, its failure ignored: a cache warmed ahead of its use, whose use makes it again
    and raises there. Not a daemon: the interpreter waits for it at exit (a process that leaves inside a
    Mitsuba call can crash)."""
    def run():
        try:
            fn(*args)
        except Exception:  # noqa: BLE001 - whoever needs the result makes it again and reports
            pass

    t = threading.Thread(target=run, daemon=False, name=name or f"warm {getattr(fn, '__name__', 'cache')}")
    t.start()
    return t


def controller():
    """The process's :class:`threadpoolctl.ThreadpoolController` (made once, after scipy's own
    OpenBLAS is loaded so that numpy's and scipy's pools are both under it)."""
    global _controller
    with _lock:
        if _controller is None:
            import scipy.linalg  # noqa: F401  (loads scipy's OpenBLAS)

            _controller = ThreadpoolController()
        return _controller


def blas_threads(n: int):
    """``with blas_threads(n):`` every BLAS library of the process on ``n`` threads inside the block
    (process-wide, as BLAS thread limits are; the previous limits come back on exit)."""
    return controller().limit(limits=int(n), user_api="blas")


def limit_blas_threads(n: int, environ: bool = True) -> list[str]:
    """Limit every BLAS library of the process to ``n`` threads for the rest of its life and, with
    ``environ``, set the usual environment variables for libraries loaded later (and child
    processes); returns the paths of the libraries limited."""
    if environ:
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ[var] = str(n)
    ctl = controller()
    ctl.limit(limits=int(n), user_api="blas")
    return [lib["filepath"] for lib in ctl.select(user_api="blas").info()]


def idle_cores() -> int:
    """BLAS threads worth using for one large product now: 2 when the machine has a second core
    free, else 1 (on a busy machine a second BLAS thread made the solver's products slower, not
    faster: measured 2.5 times slower on the shared 2-core machine at load 9). "Free": the
    1-minute load average, which counts this process's own running thread, is at most
    ``cores - 0.75`` (on 2 cores: 1.25, the solver's thread and at most a quarter of a core of
    other work; with half a core taken a second thread gains about nothing)."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    if n < 2:
        return 1
    try:
        load = os.getloadavg()[0]
    except OSError:
        return 1
    return 2 if load <= n - 0.75 else 1
