"""The first minute: the waits a new user feels, each timed as a whole fresh process, cold and warm.

``python -m validation.bench_first_minute [--runs 3] [--baseline DIR] [--out results/bench]``

Each wait is a new Python process (its imports, Mitsuba's start-up and the disk caches included), run
``--runs`` times; the figure is the median wall time. *Cold*: an empty ibrush cache folder
(``$IBRUSH_CACHE``) for every run, so every derived artefact (parsed and prepared mesh, visibility, BRDF
tables, T-SRBF projection) is computed. *Warm*: the cache left by a cold run (a new server on a machine
that has opened the scene before). Mitsuba's own kernel cache is the machine's and is not emptied.

``--baseline DIR``: a checkout of an earlier commit; its runs alternate with this tree's (A B A B ...,
paired, so a drift of the machine's load moves both) and the table gives both medians and their ratio.
The baseline runs *this* file's one-shot waits (``python -P FILE --one NAME``) with ``PYTHONPATH=DIR``:
they use only names both trees have, so the two measure the same steps.

The waits (``--one open32k`` runs the first in this process and prints its stage times as JSON):

* ``open32k`` -- what the web app does when the page opens the 32k-vertex rough-plastic scan: its scene
  loader in a worker thread (the scene read and prepared, then the preview frame: ``shaded_s``; the
  visibility, coarse first when none is stored, and the transfer engine; BLAS on the server's threads), the
  session attached and its
  first radiance frame (``first_prt_s``), then, after a coarse start, the session moved onto the full
  visibility and its frame (``prt_s``). Times from the process' start.
* ``restart`` -- the server restarted on a sessions folder whose last session (one stroke) opened the scan
  before (:func:`restart`): until that session has its first frame again (``restart_s``) and has taken one
  more stroke (``paint_s``). Warm only (the caches and the session of the first run).
* ``check`` -- ``python -m ibrush check scenes/checks.toml`` with the Mitsuba references cached (``--refs DIR``,
  the reference cache, defaults to the user's: run ``ibrush check`` once before); its derived artefacts warm.
* ``demo`` -- ``python -m ibrush demo`` (:mod:`ibrush.commands.demo`: the statue's strokes solved, compared
  with Mitsuba, exported; Blender where ``bpy`` is installed). *Cold* here is a fresh clone after set-up: the
  reference cache is the empty cache folder's too, so the 128 px Mitsuba reference is rendered; *warm* reuses
  the cache folder, reference included. Its ``steps`` (engine, solve, validate, figure, export) and
  ``cpu_s`` (the process' and its children's CPU seconds) come from ``demo.json``.
"""
from __future__ import annotations

import time

T0 = time.perf_counter()  # before the library's imports: a wait includes them

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from ibrush.core.threads import SERVER_BLAS_THREADS, limit_blas_threads  # noqa: E402
from ibrush.geometry.camera import from_request  # noqa: E402
from ibrush.web import painting  # noqa: E402
from ibrush.web.catalog import SceneCatalog  # noqa: E402
from ibrush.web.server import create_app  # noqa: E402  (the restarted server's imports)
from ibrush.web.runtime import SceneLoader  # noqa: E402
from ibrush.web.state import WebSession  # noqa: E402

try:
    from ibrush.web.state import preview_frame  # noqa: E402
except ImportError:  # a baseline tree from before the preview
    preview_frame = None
from validation.bench_solver import scan_spec  # noqa: E402  (with -P: the tree on PYTHONPATH, the baseline's own)

ROOT = Path(__file__).resolve().parents[1]
WAITS = ("open32k", "restart", "check", "demo")


# --------------------------------------------------------------------------- one wait, in this process
def open32k() -> dict:
    """Open the 32k scan as the web app does (its :class:`~ibrush.web.runtime.SceneLoader` in a worker thread, a
    new session attached when it is loaded, its first radiance frame); stage times (s from process start)."""
    out = {"import_s": time.perf_counter() - T0}
    limit_blas_threads(SERVER_BLAS_THREADS)  # as ``ibrush serve`` does before it loads anything
    tmp = Path(tempfile.mkdtemp(prefix="ibrush-first-"))
    try:
        spec, out["scene"] = scan_spec(tmp)
        entry = SceneCatalog(extra=[spec]).get("arg:0")
        loader = SceneLoader()
        p = loader.start(entry)
        web = WebSession("firstminute0001", tmp / "session", "arg:0")
        preview = getattr(loader, "preview", lambda _: None)  # (a tree before the preview has none)
        while not p.done and not p.error:
            if "shaded_s" not in out and preview("arg:0") is not None:
                preview_frame(preview("arg:0"))  # what the page is sent: it draws the shaded model
                out["shaded_s"] = time.perf_counter() - T0
            time.sleep(0.005)
        if p.error:
            raise RuntimeError(p.error)
        out["mesh_s"] = p.stamps["preview"] - T0 if getattr(p, "stamps", None) else None
        web.attach(loader.get("arg:0"))
        web.frame(fresh=True)
        out["first_prt_s"] = time.perf_counter() - T0
        out["coarse"] = bool(getattr(p, "refining", False))
        while getattr(p, "refining", False) and not p.error:
            time.sleep(0.005)
        if out["coarse"]:
            web.refine(loader.get("arg:0"))
            web.frame(fresh=True)
        out["prt_s"] = time.perf_counter() - T0
        out.setdefault("shaded_s", out["first_prt_s"])  # before the preview, the page drew nothing earlier
        out["visibility_from_cache"] = bool(loader.get("arg:0").engine.visibility.from_cache)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def _paint(web) -> None:
    """One diffuse stroke on the session (the page's paint request, without HTTP): at the vertex that faces
    the session's camera most, a warm colour, re-solved."""
    sc = web.loaded.scene
    cam = from_request(web.camera)
    to_eye = np.asarray(cam.origin, float)[None] - sc.vertices
    i = int(np.argmax(np.einsum("ij,ij->i", sc.normals, to_eye / np.linalg.norm(to_eye, axis=1, keepdims=True))))
    web.stroke_counter += 1
    st = painting.new_stroke(sc, str(web.stroke_counter), "diffuse", np.array([0.9, 0.5, 0.3]), 20,
                             sc.vertices[i:i + 1].astype(float), cam)

    def edit(doc):
        doc.strokes.append(st)
        web.solve(doc)
    web.apply(f"paint diffuse stroke {st.id}", edit)


def restart() -> dict:
    """A server restarted on the sessions folder ``$IBRUSH_FIRST_SESSIONS`` (``ibrush serve``'s app: its
    imports, the preload of the last session's scene) until that session paints again: it is opened, gets
    its first radiance frame (``restart_s``) and takes one more stroke, solved (``paint_s``). The folder's
    first run makes the session (one stroke) and reports nothing."""
    out = {"import_s": time.perf_counter() - T0}
    limit_blas_threads(SERVER_BLAS_THREADS)
    root = Path(os.environ["IBRUSH_FIRST_SESSIONS"])
    root.mkdir(parents=True, exist_ok=True)
    spec, out["scene"] = scan_spec(root)  # the same scene file every run (the session names it)
    state = create_app(SceneCatalog(extra=[spec]), root / "sessions", "arg:0").state.ibrush
    state.preload()
    recent = state.recent(1)
    web = state.create("arg:0") if not recent else state.get(recent[0]["id"])
    p = state.loader.progress("arg:0")
    while (not p.done or getattr(p, "refining", False)) and not p.error:  # (the first run casts: the full one)
        time.sleep(0.005)
    if p.error:
        raise RuntimeError(p.error)
    web.attach(state.loader.get("arg:0"))
    web.frame(fresh=True)
    out["restart_s"] = time.perf_counter() - T0
    _paint(web)
    web.frame()
    out["paint_s"] = time.perf_counter() - T0
    out["strokes"] = len(web.doc.strokes)
    if recent:
        web.undo()  # the next run finds the same session (one stroke)
    return out if recent else {}


# --------------------------------------------------------------------------- many runs, fresh processes
def _run(name: str, tree: Path, cache: Path, refs: str | None) -> dict:
    """One wait as a fresh process of ``tree``: its stage times and ``wall_s``, the whole process."""
    env = dict(os.environ, PYTHONPATH=str(tree), IBRUSH_CACHE=str(cache), IBRUSH_FIRST_SESSIONS=str(cache / "restart"))
    if refs:
        env["IBRUSH_REFERENCE_CACHE"] = refs
    out_dir = Path(tempfile.mkdtemp(prefix="ibrush-first-out-"))
    if name == "check":  # exactly what the user runs
        cmd = [sys.executable, "-m", "ibrush", "check", str(tree / "scenes" / "checks.toml"), "--out", str(out_dir)]
    elif name == "demo":
        cmd = [sys.executable, "-m", "ibrush", "demo", "--out", str(out_dir)]
    else:
        cmd = [sys.executable, "-P", str(Path(__file__).resolve()), "--one", name]
    t = time.perf_counter()
    try:
        p = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=str(tree))
        wall = time.perf_counter() - t
        if p.returncode != 0:
            raise RuntimeError(f"{name} in {tree} failed (exit {p.returncode}):\n{p.stderr[-2000:]}")
        if name in ("open32k", "restart"):
            stages = json.loads(p.stdout.strip().splitlines()[-1])
        elif name == "demo" and (out_dir / "demo.json").exists():  # (an older tree's demo writes none)
            d = json.loads((out_dir / "demo.json").read_text())
            stages = {"cpu_s": d["cpu_seconds"], "steps": d["steps"], "rel_rmse": d["rel_rmse"]}
        else:
            stages = {}
    finally:
        shutil.rmtree(out_dir, ignore_errors=True)
    return {"wall_s": wall, **stages}


def measure(runs: int = 3, baseline: Path | None = None, refs: str | None = None, log=print,
            waits=WAITS) -> dict:
    """``{wait: {tree: [run dicts]}}`` for the cold and warm opens, the cached check and the cold and warm
    demo (module docstring); ``waits``: the subset of :data:`WAITS` to time."""
    refs = refs or os.environ.get("IBRUSH_REFERENCE_CACHE") or str(
        Path(os.environ.get("IBRUSH_CACHE", Path.home() / ".cache" / "ibrush")) / "references")
    trees = {"after": ROOT} if baseline is None else {"after": ROOT, "before": Path(baseline).resolve()}
    warm = {t: Path(tempfile.mkdtemp(prefix=f"ibrush-first-warm-{t}-")) for t in trees}
    results: dict = {}
    try:
        for t, tree in trees.items():  # fill each tree's warm cache (and its own kernel caches) once
            for wait in ("open32k", "restart", "check", "demo"):  # (restart's first run makes its session)
                if wait in waits:
                    _run(wait, tree, warm[t], None if wait == "demo" else refs)
        for wait, cold in (("open32k", True), ("open32k", False), ("restart", False), ("check", False), ("demo", True),
                           ("demo", False)):
            if wait not in waits:
                continue
            label = f"{wait} {'cold' if cold else 'warm'}"
            for _ in range(runs):
                for t, tree in trees.items():
                    cache = Path(tempfile.mkdtemp(prefix="ibrush-first-cold-")) if cold else warm[t]
                    try:
                        # the demo keeps its references in its cache folder: cold is a fresh clone's
                        r = _run(wait, tree, cache, None if wait == "demo" else refs)
                    finally:
                        if cold:
                            shutil.rmtree(cache, ignore_errors=True)
                    r["load_average"] = os.getloadavg()[0]
                    results.setdefault(label, {}).setdefault(t, []).append(r)
                    log(f"{label} [{t}]: {r['wall_s']:.2f} s")
    finally:
        for d in warm.values():
            shutil.rmtree(d, ignore_errors=True)
    return results


def summary(results: dict) -> list[dict]:
    """One row per wait and figure: medians of each tree and the paired median ratio after / before."""
    rows = []
    for label, by_tree in results.items():
        keys = [k for k in ("shaded_s", "first_prt_s", "prt_s", "restart_s", "paint_s", "wall_s", "cpu_s")
                if k in by_tree["after"][0]]
        for k in keys:
            row = {"wait": label, "figure": k}
            for t, runs in by_tree.items():
                if k not in runs[0]:
                    continue
                row[t] = float(np.median([r[k] for r in runs]))
            if "before" in row:
                row["ratio"] = float(np.median([a[k] / b[k] for a, b in zip(by_tree["after"], by_tree["before"])]))
            rows.append(row)
    return rows


def markdown(rows: list[dict], runs: int) -> list[str]:
    md = [f"## The first minute (fresh processes, medians of {runs} runs; load average "
          f"{os.getloadavg()[0]:.1f} at the end)", "",
          "| wait | figure | before (s) | after (s) | after / before |", "|---|---|---|---|---|"]
    for r in rows:
        before = f"{r['before']:.2f}" if "before" in r else "–"
        ratio = f"{r['ratio']:.2f}" if "ratio" in r else "–"
        md.append(f"| {r['wait']} | {r['figure']} | {before} | {r['after']:.2f} | {ratio} |")
    md += ["", "`restart_s` / `paint_s`: the restarted server's last session has its first frame / has taken a "
           "stroke; `shaded_s`: the page is sent a shaded model (the unshadowed preview frame; before it, the first "
           "PRT frame); `first_prt_s`: the first PRT frame (on coarse visibility when nothing is cached); "
           "`prt_s`: the PRT frame on the full visibility; `wall_s`: the whole process; `cpu_s` (the demo): "
           "the CPU seconds of its work (the Blender child included, imports not); times from the process' start."]
    return md


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m validation.bench_first_minute", description=__doc__.split("\n")[0])
    ap.add_argument("--one", choices=["open32k", "restart"], help="run one wait in this process and print its stage times")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--baseline", type=Path, help="a checkout of an earlier commit, timed in turn with this one")
    ap.add_argument("--refs", help="the Mitsuba reference cache for the check (default: the user's)")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "bench")
    ap.add_argument("--waits", default=",".join(WAITS), help=f"comma-separated subset of {','.join(WAITS)}")
    args = ap.parse_args(argv)
    if args.one:
        print(json.dumps(open32k() if args.one == "open32k" else restart()))
        return 0
    waits = tuple(w for w in args.waits.split(",") if w)
    if set(waits) - set(WAITS):
        ap.error(f"--waits: unknown {sorted(set(waits) - set(WAITS))}")
    results = measure(args.runs, args.baseline, args.refs, waits=waits)
    rows = summary(results)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "first_minute.json").write_text(json.dumps({"rows": rows, "runs": results}, indent=1))
    md = markdown(rows, args.runs)
    (args.out / "first_minute.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
