"""Rough timings of the web app on a mesh of ~24k vertices (``python -m ibrush.web.bench``).

Two measurements, as the issue asks:

* **painting update rate**: a stroke painted with real mouse events in headless Chromium,
  a mouse move every ~15 ms for several seconds; the rate is radiance frames received per second
  of painting (each frame = the stroke grown, the lighting re-solved, T' L, streamed, drawn).
  The server side alone (grow + solve + radiance + frame packing, no browser) is timed too.
* **refresh after a camera stop**: orbit with the mouse and release; the time from the orbit
  controls' ``end`` event to the first frame drawn with the rebuilt view transfer.

Chromium here renders WebGL on the CPU (SwiftShader) and shares the machine's cores with the
server, so the browser numbers are a pessimistic indication of what a desktop with a GPU sees.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np

from ..core.threads import SERVER_BLAS_THREADS, limit_blas_threads
from ..geometry.raycast import surface_points
from . import painting
from .catalog import SceneCatalog
from .runtime import SceneLoader
from .state import WebSession, camera_from_request

#: the default mesh, under ``$IBRUSH_DATA`` (a folder holding ``meshes/``; the project machines'
#: shared data folder): the 23k-vertex Stanford dragon
DRAGON = "meshes/dragon_vrip_res3.ply"


def default_scene() -> str | None:
    """``$IBRUSH_DATA/meshes/dragon_vrip_res3.ply`` when it exists, else ``None`` (then give --scene)."""
    root = os.environ.get("IBRUSH_DATA")
    if root and (Path(root) / DRAGON).exists():
        return str(Path(root) / DRAGON)
    return None


#: Chromium's command-line switches for the headless page (no GPU, no background traffic)
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run"]


def free_port() -> int:
    """A free TCP port on 127.0.0.1 (free when asked; the caller binds it soon after)."""
    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        return sk.getsockname()[1]


def start_server(spec: str, port: int, sessions, log_path, timeout: float = 120.0) -> subprocess.Popen:
    """``ibrush serve SPEC --port PORT --sessions SESSIONS`` in a subprocess (output appended to
    ``log_path``), returned once ``/api/info`` answers. A server that exits first, or does not answer
    within ``timeout`` seconds (then it is killed), is a ``RuntimeError`` carrying the end of its log."""
    log_path = Path(log_path)
    with open(log_path, "ab") as log:
        proc = subprocess.Popen([sys.executable, "-m", "ibrush", "serve", spec, "--port", str(port), "--no-browser",
                                 "--sessions", str(sessions)], cwd=Path(__file__).resolve().parents[2], stdout=log,
                                stderr=subprocess.STDOUT)
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if proc.poll() is not None:
            raise RuntimeError(f"ibrush serve exited: {log_path.read_text()[-2000:]}")
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/info", timeout=2) as r:
                if r.status == 200:
                    return proc
        except OSError:
            time.sleep(0.2)
    proc.kill()
    proc.wait(10)
    raise RuntimeError(f"ibrush serve did not answer within {timeout:g} s: {log_path.read_text()[-2000:]}")


def stop_server(proc: subprocess.Popen) -> None:
    """Terminate an :func:`start_server` process (killed if it has not exited after 30 s)."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


#: true in the page once it has drawn its session's first frame and received a frame of the session on the
#: full visibility (a scene with none stored opens first on a coarse cast, ``scene.refining``, and the
#: refined session's first frame replaces what was set on the viewer before it)
PAGE_READY = "window.ibrushStats && window.ibrushStats.ready && window.ibrushStats.full"


@contextlib.contextmanager
def served_page(spec: str, viewport=(1280, 800), ready_timeout_ms: int = 600_000,
                chromium: str = "/usr/bin/chromium"):
    """``ibrush serve SPEC`` in a subprocess on a free local port (sessions in a temporary folder,
    its output in ``serve.log`` beside them, :func:`start_server`) and headless Chromium (Playwright)
    on the page, waited until the page says it is ready (``window.ibrushStats.ready``) and its session is
    on the full visibility (a scene with none stored opens first on a coarse cast, ``scene.refining``:
    what a caller measures or screenshots would otherwise change under it).

    Yields ``(page, url, errors)``: the Playwright page (``viewport`` = (width, height) CSS pixels),
    ``http://127.0.0.1:PORT`` and the list collecting the page's uncaught errors. On exit the
    browser is closed and the server stopped. A server that exits before answering is a
    ``RuntimeError`` carrying the end of its log."""
    from playwright.sync_api import sync_playwright

    port = free_port()
    with tempfile.TemporaryDirectory(prefix="ibrush-page-") as tmp:
        proc = start_server(spec, port, Path(tmp) / "sessions", Path(tmp) / "serve.log")
        url = f"http://127.0.0.1:{port}"
        try:
            with sync_playwright() as pw:
                b = pw.chromium.launch(executable_path=chromium, headless=True, args=CHROMIUM_ARGS)
                try:
                    pg = b.new_context(viewport={"width": viewport[0], "height": viewport[1]}).new_page()
                    errors: list[str] = []
                    pg.on("pageerror", lambda e: errors.append(str(e)))
                    pg.goto(url + "/")
                    pg.wait_for_function(PAGE_READY, timeout=ready_timeout_ms)
                    yield pg, url, errors
                finally:
                    b.close()
        finally:
            stop_server(proc)


def server_side(spec: str, n_points: int = 120, brush: str = "diffuse") -> dict:
    """Grow a stroke point by point through the session code itself (no HTTP, no browser)."""
    limit_blas_threads(SERVER_BLAS_THREADS)   # as ibrush serve
    cat = SceneCatalog(extra=[spec])
    loaded = SceneLoader().load_now(cat.get("arg:0"))
    with tempfile.TemporaryDirectory() as d:
        s = WebSession("benchsession0001", Path(d) / "s", "arg:0")
        s.attach(loaded)
        sc = loaded.scene
        cam = camera_from_request(s.camera)
        cols = np.linspace(0.3, 0.7, 4 * n_points) * cam.width
        rows = np.full(len(cols), 0.45 * cam.height) + 30 * np.sin(np.linspace(0, 6, len(cols)))
        o, dd = cam.pixel_rays(cols, rows)
        P, prim, _ = surface_points(sc, o, dd)
        P = P[prim >= 0][::4][:n_points]
        t0 = time.perf_counter()
        st = painting.new_stroke(sc, "1", brush, [0.8, 0.3, 0.1], 12.0, P[:1], cam)

        def edit(doc):
            doc.strokes.append(st)
            s.solve(doc)
        s.apply("paint", edit, "g")
        s.frame()
        first = time.perf_counter() - t0
        steps = []
        for p in P[1:]:
            t = time.perf_counter()
            cur = s.doc.strokes[-1]
            nxt = painting.extend_stroke(sc, cur, p[None])

            def edit2(doc, nxt=nxt):
                doc.strokes[-1] = nxt
                s.solve(doc)
            s.apply("paint", edit2, "g")
            s.frame()
            steps.append(time.perf_counter() - t)
        # view rebuild after a camera move (server side of the refresh)
        views = []
        for k in range(5):
            c = dict(s.camera)
            a = 0.15 * (k + 1)
            o = np.array(c["origin"]) - np.array(c["target"])
            R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
            c["origin"] = (np.array(c["target"]) + R @ o).tolist()
            t = time.perf_counter()
            s.set_camera(c, save=False)
            s.frame(fresh=True)
            views.append(time.perf_counter() - t)
        return {"vertices": sc.n_vertices, "painted_vertices": int(s.doc.strokes[-1].n_vertices),
                "lights": int(s.doc.lighting.n), "first_stroke_s": round(first, 4),
                "update_ms_median": round(1000 * statistics.median(steps), 2),
                "update_ms_p90": round(1000 * sorted(steps)[int(0.9 * len(steps))], 2),
                "server_updates_per_s": round(1.0 / statistics.median(steps), 1),
                "view_rebuild_ms_median": round(1000 * statistics.median(views), 1)}


def browser_side(spec: str, seconds: float = 4.0, orbits: int = 5) -> dict:
    """Paint and orbit with real mouse events in headless Chromium against ``ibrush serve``."""
    with served_page(spec) as (pg, url, _errors):
        pg.wait_for_timeout(500)
        box = pg.locator("#view3d").bounding_box()
        cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        # find a point on the model near the centre
        hit = None
        for dx in range(0, 200, 10):
            for sx in (1, -1):
                if pg.evaluate(f"!!window.ibrushViewer.pick({cx + sx * dx}, {cy})"):
                    hit = (cx + sx * dx, cy)
                    break
            if hit:
                break
        pg.keyboard.press("b")
        pg.mouse.move(*hit)
        pg.mouse.down()
        t0 = time.time()
        i = 0

        while time.time() - t0 < seconds:
            i += 1
            pg.mouse.move(hit[0] + 60 * math.sin(i / 15), hit[1] + 40 * math.sin(i / 23))
            pg.wait_for_timeout(15)
        pg.mouse.up()
        pg.wait_for_timeout(1500)
        rate = pg.evaluate("window.ibrushStats.paintRate")
        moves = i / seconds
        # the same with pointer events dispatched inside the page at 60 Hz (no round trip to
        # the test driver per event: what a user's mouse delivers)
        pg.keyboard.press("b")
        synth = pg.evaluate(f"""() => new Promise((resolve) => {{
          const c = document.getElementById('view3d'); let i = 0;
          const ev = (type, x, y) => c.dispatchEvent(new PointerEvent(type, {{ bubbles: true, cancelable: true,
            clientX: x, clientY: y, button: 0, buttons: type === 'pointerup' ? 0 : 1, pointerId: 1,
            pointerType: 'mouse', isPrimary: true }}));
          const x0 = {hit[0]}, y0 = {hit[1] + 25};
          ev('pointerdown', x0, y0);
          const t0 = performance.now();
          const timer = setInterval(() => {{
            i++;
            ev('pointermove', x0 + 60 * Math.sin(i / 15), y0 + 40 * Math.sin(i / 23));
            if (performance.now() - t0 > {1000 * seconds}) {{
              clearInterval(timer); ev('pointerup', x0, y0);
              setTimeout(() => resolve([window.ibrushStats.paintRate, i * 1000 / (performance.now() - t0)]), 1500);
            }}
          }}, 16);
        }})""")
        # orbit and release, measure the refresh after the stop
        refresh = []
        for k in range(orbits):
            x0, y0 = box["x"] + 40, box["y"] + 60
            pg.keyboard.press("n")
            pg.mouse.move(x0, y0)
            pg.mouse.down()
            for j in range(8):
                pg.mouse.move(x0 + 12 * j * (1 if k % 2 == 0 else -1), y0 + 3 * j)
                pg.wait_for_timeout(20)
            pg.evaluate("window.ibrushStats.refreshMs = null")
            pg.mouse.up()
            pg.wait_for_function("window.ibrushStats.refreshMs !== null", timeout=60_000)
            refresh.append(pg.evaluate("window.ibrushStats.refreshMs"))
            pg.wait_for_timeout(300)
        pg.screenshot(path=str(Path("results/web") / "bench_24k.png")) if Path("results/web").exists() else None
    return {"browser_paint_updates_per_s": round(rate, 1) if rate else None,
            "mouse_moves_per_s": round(moves, 1),
            "browser_paint_updates_per_s_inpage_events": round(synth[0], 1) if synth[0] else None,
            "inpage_events_per_s": round(synth[1], 1),
            "refresh_ms": [round(r) for r in refresh], "refresh_ms_median": round(statistics.median(refresh))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", default=None, help="scene spec (default: the 23k-vertex dragon under $IBRUSH_DATA)")
    p.add_argument("--no-browser", action="store_true")
    p.add_argument("--brush", default="diffuse", choices=("diffuse", "specular"))
    p.add_argument("--out", help="write the numbers as JSON here")
    a = p.parse_args(argv)
    a.scene = a.scene or default_scene()
    if a.scene is None:
        print(f"skipped: no --scene given and no $IBRUSH_DATA/{DRAGON}")
        return 0
    out = {"scene": a.scene, "server": server_side(a.scene, brush=a.brush)}
    print(json.dumps(out["server"]), flush=True)
    if not a.no_browser:
        out["browser"] = browser_side(a.scene)
        print(json.dumps(out["browser"]), flush=True)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
