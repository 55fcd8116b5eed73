"""Running a study's task graph: in this process, on a ``LocalCluster``, or on a Dask cluster.

A study (:mod:`validation.study`, :mod:`validation.recovery`) is a list of :class:`Task`:
Mitsuba references, engine precomputations (visibility casts), stroke sets and cells. Each task
names the store object it writes (:mod:`validation.store`, content-hash keyed) and the tasks it
needs; tasks pass **store keys**, never arrays, so what a task computed lives in the store the
client and the workers share, not in a worker's memory.

:func:`run_graph` submits only what the store lacks (a rerun computes only missing cells), and
every task first looks in the store: when Dask reruns a task because the worker holding its
result died, or retries one whose worker died mid-task, a finished result is read, not computed
again. Results are written as each task finishes, so an interrupted sweep resumes.

Schedulers:

* ``"serial"``: every task in this process, in order (the reference run for the identity check);
* ``None`` / ``"local"``: a ``distributed.LocalCluster`` sized to this machine -- one process per
  core (``n_workers`` to change), one thread each, started with ``spawn`` (each worker starts
  Mitsuba and Dr.Jit itself; nothing of the client's Dr.Jit state or LLVM thread pool is inherited);
* ``"tcp://HOST:8786"``: an existing scheduler (``dask scheduler`` + ``dask worker`` processes);
  the workers need this project installed (the same version) and the scene and mesh files at
  the paths of the study file, and the store URL must be one they can reach.

Threads: each task runs with BLAS limited to one thread (:func:`ibrush.core.threads.limit_blas_threads`, as
the web server does; Dask's nanny also sets ``OMP/OPENBLAS/MKL_NUM_THREADS=1``) and Dr.Jit with
``$IBRUSH_DRJIT_THREADS`` threads when set (a ``LocalCluster`` sets it to cores / workers, so two
workers on two cores do not run four LLVM threads). Measured: results are bit-identical across
these thread counts, so a serial run and a cluster run give the same numbers.
"""
from __future__ import annotations

import importlib
import importlib.util
import os
import socket
import sys
import time
import uuid
from dataclasses import dataclass, field

from tqdm import tqdm

from ibrush.core.backend import drjit
from ibrush.core.threads import limit_blas_threads

from .refcache import use
from .store import Store, content_key


@dataclass(frozen=True)
class Task:
    """One node of a study's graph.

    ``fn`` is ``"module:function"``, called as ``fn(store, task)``; it writes the store object
    ``kind/key.ext`` (last, once everything else it writes is there) and returns a small
    JSON-able dict (its timings). ``deps`` are keys of tasks that must be done first.
    """

    key: str
    kind: str
    ext: str
    fn: str
    spec: dict = field(hash=False, compare=False)
    deps: tuple = ()
    label: str = ""
    is_cell: bool = False

    @property
    def dask_key(self) -> str:
        return f"{self.kind}-{self.key}"


class TaskGraph:
    """A study's graph as it is built: each key added once (the first task given for it is kept), the
    precomputations (references, casts, fits) in the order added, then the cells in the order added."""

    def __init__(self):
        self._seen: set = set()
        self._tasks: list = []
        self._cells: list = []

    def add(self, task: Task) -> str:
        """Add ``task`` unless its key is in the graph already; returns its key (for ``deps``)."""
        if task.key not in self._seen:
            self._seen.add(task.key)
            (self._cells if task.is_cell else self._tasks).append(task)
        return task.key

    def tasks(self) -> list:
        """What :func:`run_graph` takes: the precomputations, then the cells."""
        return self._tasks + self._cells


def add_run_arguments(ap, *, study_help: str, out: str) -> None:
    """The arguments every study's command line shares: ``--study`` (``study_help``), ``--out`` (default
    ``out``), ``--store``, ``--scheduler`` and ``--workers`` (what :func:`run_graph` takes)."""
    ap.add_argument("--study", help=study_help)
    ap.add_argument("--out", default=out)
    ap.add_argument("--store", help="result store: a folder or any fsspec URL the workers reach (default: --out)")
    ap.add_argument("--scheduler", default="local",
                    help="'local' (a LocalCluster on this machine, default), 'serial' (this process) or the address "
                         "of a running Dask scheduler, tcp://HOST:8786")
    ap.add_argument("--workers", type=int, help="LocalCluster worker processes (default: one per core)")


@dataclass
class RunStats:
    """What :func:`run_graph` did: tasks computed / found in the store per kind, the compute
    seconds of each computed task (``seconds[key]``), the wall time, workers and scheduler (``"serial"``,
    ``"local"``, the ``tcp://`` address asked for, or ``"client <address>"`` when a client was passed in)."""

    computed: dict = field(default_factory=dict)
    cached: dict = field(default_factory=dict)
    repeated: list = field(default_factory=list)  # keys computed more than once (should stay empty)
    run_id: str = ""
    seconds: dict = field(default_factory=dict)
    wall_s: float = 0.0
    n_workers: int = 1
    scheduler: str = "serial"
    dashboard: str = ""

    @property
    def total_compute_s(self) -> float:
        return float(sum(self.seconds.values()))


_ready = False


def setup_process() -> None:
    """Thread limits for study tasks in this process (module docstring); idempotent."""
    global _ready
    if _ready:
        return

    limit_blas_threads(1, environ=False)
    n = os.environ.get("IBRUSH_DRJIT_THREADS")
    if n:
        drjit().set_thread_count(max(1, int(n)))
    _ready = True


def execute(store_url: str, task: Task, run_id: str = "", *deps) -> dict:
    """Run ``task`` unless its result is in the store; ``deps`` only order the tasks.

    A computed task also writes ``log/<run_id>/<key>-<random>.json`` (kind, seconds, process), so
    the client counts what was computed, and how often, from the store: a task whose worker died
    before the client heard of it still counts once, and a finished task computed twice would show.
    Before it starts it writes ``log/<run_id>/begun/<key>-<random>.json``: a worker killed after the
    task's result reached the store but before its log entry did leaves a begun entry and the result,
    and the task counts as computed once by this run (not as found in the store)."""
    store = Store(store_url)
    if store.exists(task.kind, task.key, task.ext):
        return {"key": task.key, "cached": True}
    setup_process()
    if run_id:
        store.put_json(f"log/{run_id}/begun", f"{task.key}-{uuid.uuid4().hex[:8]}",
                       {"key": task.key, "kind": task.kind, "process": f"{socket.gethostname()}:{os.getpid()}"})
    mod, name = task.fn.split(":")
    fn = getattr(importlib.import_module(mod), name)

    t0 = time.perf_counter()
    with use(store.references()):  # Mitsuba references come from / go to the store's reference cache
        info = fn(store, task) or {}
    seconds = time.perf_counter() - t0
    if run_id:
        store.put_json(f"log/{run_id}", f"{task.key}-{uuid.uuid4().hex[:8]}",
                       {"key": task.key, "kind": task.kind, "seconds": seconds,
                        "process": f"{socket.gethostname()}:{os.getpid()}", **info})
    return {"key": task.key, "cached": False, "seconds": seconds, **info}


def read_log(store: Store, run_id: str) -> list[dict]:
    """The computations of run ``run_id`` (see :func:`execute`)."""
    return [store.get_json(f"log/{run_id}", k) for k in sorted(store.keys(f"log/{run_id}", "json"))]


def begun_keys(store: Store, run_id: str) -> set:
    """The keys of the tasks run ``run_id`` began (see :func:`execute`), from the entries' names alone
    (``<key>-<random>``: nothing is read)."""
    return {k.rsplit("-", 1)[0] for k in store.keys(f"log/{run_id}/begun", "json")}


def _needed(tasks: list[Task], store: Store) -> tuple[list[Task], set]:
    """Tasks to run (topological order) and keys already in the store."""
    by_key = {t.key: t for t in tasks}
    done = {t.key for t in tasks if store.exists(t.kind, t.key, t.ext)}
    need: set = set()

    def visit(k):
        if k in need or k in done:
            return
        need.add(k)
        for d in by_key[k].deps:
            visit(d)

    for t in tasks:
        if t.is_cell:
            visit(t.key)
    order, seen = [], set()

    def topo(k):
        if k in seen:
            return
        seen.add(k)
        for d in by_key[k].deps:
            if d in need:
                topo(d)
        order.append(by_key[k])

    for t in tasks:
        if t.key in need:
            topo(t.key)
    return order, done


def dashboard_line(client) -> str:
    """The dashboard link, or why there is none."""
    if importlib.util.find_spec("bokeh") is None:
        return "Dask dashboard: unavailable (bokeh is not installed: pip install bokeh)"
    link = getattr(client, "dashboard_link", None)
    return f"Dask dashboard: {link}" if link else "Dask dashboard: unavailable"


def local_cluster(n_workers: int | None = None, *, dashboard: bool = True):
    """A ``LocalCluster`` sized to this machine (module docstring)."""
    from distributed import LocalCluster

    cores = os.cpu_count() or 1
    n = max(1, int(n_workers or cores))
    env = {"IBRUSH_DRJIT_THREADS": str(max(1, cores // n))}
    for k in ("PYTHONPATH", "IBRUSH_CACHE"):
        if k in os.environ:
            env[k] = os.environ[k]
    import dask

    with dask.config.set({"distributed.worker.multiprocessing-method": "spawn"}):
        return LocalCluster(n_workers=n, threads_per_worker=1, processes=True, env=env,
                            dashboard_address=":0" if dashboard else None, silence_logs=40)


def run_graph(tasks: list[Task], store: Store, *, scheduler: str | None = None, n_workers: int | None = None,
              progress: bool = True, desc: str = "study", client=None, log=print) -> RunStats:
    """Compute every cell of ``tasks`` missing from ``store`` (module docstring)."""
    t_start = time.perf_counter()
    order, done = _needed(tasks, store)
    stats = RunStats(run_id=time.strftime("%Y%m%dT%H%M%S") + "-" + uuid.uuid4().hex[:6])
    for t in tasks:
        if t.key in done:
            stats.cached[t.kind] = stats.cached.get(t.kind, 0) + 1
    n_cells = sum(t.is_cell for t in order)
    total_cells = sum(t.is_cell for t in tasks)
    bar = tqdm(total=total_cells, initial=total_cells - n_cells, desc=desc, unit="cell", disable=not progress,
               file=sys.stderr, dynamic_ncols=True)

    def finished(task, res):
        if task.is_cell:
            bar.update(1)
            bar.set_postfix_str(task.label[:60])

    try:
        if not order:
            pass
        elif scheduler == "serial" and client is None:
            for task in order:
                finished(task, execute(store.url, task, stats.run_id))
        else:
            _run_dask(order, store, scheduler, n_workers, finished, stats, client, log)
    finally:
        bar.close()
    stats.wall_s = time.perf_counter() - t_start
    kinds = {t.key: t.kind for t in tasks}
    times: dict = {}
    for entry in read_log(store, stats.run_id) if order else []:
        times.setdefault(entry["key"], []).append(float(entry["seconds"]))
    begun = begun_keys(store, stats.run_id) if order else set()
    for t in order:  # its worker died between the result's write and the log's: computed once, its time lost
        if t.key not in times and t.key in begun and store.exists(t.kind, t.key, t.ext):
            times[t.key] = []
    for key, secs in times.items():
        stats.computed[kinds.get(key, "?")] = stats.computed.get(kinds.get(key, "?"), 0) + 1
        if secs:
            stats.seconds[key] = secs[-1]
        if len(secs) > 1:
            stats.repeated.append(key)
    for t in order:
        if t.key not in times:  # found in the store when it ran (another run made it meanwhile)
            stats.cached[t.kind] = stats.cached.get(t.kind, 0) + 1
    if scheduler == "serial" and client is None:
        stats.scheduler, stats.n_workers = "serial", 1
    return stats


def _run_dask(order, store, scheduler, n_workers, finished, stats, client, log):
    from distributed import Client, as_completed

    own_cluster = own_client = None
    try:
        if client is None:
            if scheduler in (None, "local"):
                own_cluster = local_cluster(n_workers)
                own_client = client = Client(own_cluster)
            else:
                own_client = client = Client(scheduler, timeout="30s")
        # a client passed in runs the tasks wherever it is connected, whatever ``scheduler`` says
        stats.scheduler = (scheduler or "local") if own_client is not None else f"client {client.scheduler.address}"
        stats.dashboard = dashboard_line(client)
        stats.n_workers = len(client.scheduler_info(n_workers=-1).get("workers", {}))
        if log:
            log(f"{stats.dashboard} ({stats.n_workers} workers, scheduler {client.scheduler.address})")
        futures, by_future = {}, {}
        tag = content_key({"store": store.url})[:8]  # two stores never share a Dask key
        for task in order:
            deps = [futures[d] for d in task.deps if d in futures]
            f = client.submit(execute, store.url, task, stats.run_id, *deps, key=f"{task.dask_key}-{tag}", pure=False,
                              retries=2)
            futures[task.key] = f
            by_future[f.key] = task
        for f in as_completed(list(futures.values())):
            task = by_future[f.key]
            try:
                res = f.result()
            except Exception as exc:
                raise RuntimeError(f"study task {task.kind} {task.label or task.key} failed: {exc}") from exc
            finished(task, res)
            f.release()
    finally:
        if own_client is not None:
            own_client.close()
        if own_cluster is not None:
            own_cluster.close()


def summary_line(stats, n_rows: int, kind: str = "cells") -> str:
    """One line: how many of the ``n_rows`` cells (store objects of ``kind``) were computed, and the times."""
    n = stats.computed.get(kind, 0)
    per = stats.total_compute_s / n if n else float("nan")
    return (f"{n} of {n_rows} cells computed ({stats.scheduler}, {stats.n_workers} worker(s)): "
            f"{per:.1f} s compute per cell, {stats.total_compute_s:.0f} s total compute "
            f"(references and casts included), {stats.wall_s:.0f} s wall"
            + (f", {n / (stats.wall_s / 60):.2f} cells per minute" if n and stats.wall_s > 0 else ""))
