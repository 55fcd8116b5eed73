"""Bounded work (issue 27), timed: how fast a stroke behind its camera is refused, how long the work
with no checkpoint inside holds a session at the largest size the limits let in (an env map of
4096 x 2048 pixels: the import's save encodes it as EXR under the session's lock, and its download
encodes it again), how soon ``ibrush serve`` stops on SIGTERM with an env-map export at the
work budget in flight, and with the import of a map at the size limit in flight (its decode, split,
lobe-count choice and fit, before the lock), and the worst-case solve at the limits (as many strokes
as the session's painted-vertex limit, :data:`~ibrush.web.models.MAX_PAINTED_VERTICES`, lets in, at
the most lobes the page offers, 642, on the default scene, every stroke from its own camera, cold)
under the action's deadline.

    python -m validation.bounded [--repeats 5] [--only import_sigterm,solve]

Targets: the refusal within 1 s (it was a 500 MemoryError at points 1.0 apart, a 200 after 31 s with
the session locked at 1e-6 apart); the wait of an action sent during the import at the size limit
(the session's lock held for the import's save) within the 30 s an action may hold its session
(``web.app.ACTION_SECONDS``; the import's decode and fit run before, outside the lock); the server
stopped within 5 s of SIGTERM, during an export and during the import (it was not in 20 s); the
worst-case solve done within the 30 s (past the painted-vertex limit an edit is refused before it). Prints one JSON object (medians and maxima);
exits 1 when a target is missed."""
from __future__ import annotations

import argparse
import json
import signal
import statistics
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

import httpx
import numpy as np

from ibrush import strokes as S
from ibrush.core.cancel import Cancelled, deadline
from ibrush.geometry.camera import from_request
from ibrush.geometry.raycast import surface_points
from ibrush.geometry.scene import load_scene
from ibrush.io.images import exr_bytes
from ibrush.solver.paper import Solver
from ibrush.strokes.surface import surface_index
from ibrush.web.app import ACTION_SECONDS
from ibrush.web.models import MAX_ENVMAP_PIXELS, MAX_PAINTED_VERTICES, MAX_STROKES
from validation.web_soak import Server

SCENE = "builtin:sphere"


def _ready(http, sid) -> dict:
    for _ in range(3000):
        st = http.get(f"/api/sessions/{sid}").json()
        if st.get("ready"):
            return st
        time.sleep(0.1)
    raise RuntimeError("the scene did not load")


def _limit_map() -> bytes:
    """An EXR of :data:`~ibrush.web.models.MAX_ENVMAP_PIXELS` (4096 x 2048): a sky, a sun and per-texel
    noise of 16 levels (39 MB: compressing badly, and still within the 64 MB upload limit, which a map
    of full float noise, 91 MB, is not)."""
    H = int(np.sqrt(MAX_ENVMAP_PIXELS / 2))
    rng = np.random.default_rng(0)
    img = np.empty((H, 2 * H, 3), np.float32)
    img[: H // 2], img[H // 2:] = (0.5, 0.7, 1.2), (0.3, 0.25, 0.2)
    img *= (1 + 0.05 * rng.integers(-8, 8, img.shape) / 16).astype(np.float32)
    img[H // 5: H // 5 + 8, H // 2: H // 2 + 8] = 5e3
    return exr_bytes(img)


def _map_at_limit(http, sid, repeats: int) -> dict:
    """The import of a map at the size limit (its EXR written by the session's save, under the lock),
    the longest an action sent during it waited (the lock's hold), and the map's download."""
    data = _limit_map()
    imports, queued, downloads, codes = [], [], [], set()
    for _ in range(max(1, repeats // 2)):
        done = []

        def upload():
            t0 = time.monotonic()
            r = http.post(f"/api/sessions/{sid}/lighting/envmap", files={"file": ("limit.exr", data)})
            done.append((time.monotonic() - t0, r.status_code))
        t = threading.Thread(target=upload)
        t.start()
        while t.is_alive():  # one action after the other while the import runs: the longest is the lock's hold
            t0 = time.monotonic()
            http.put(f"/api/sessions/{sid}/tonemap", json={"key": 0.18})
            queued.append(time.monotonic() - t0)
        t.join()
        imports.append(done[0][0])
        codes.add(done[0][1])
        t0 = time.monotonic()
        r = http.get(f"/api/sessions/{sid}/export/env.exr")
        downloads.append(time.monotonic() - t0)
        codes.add(r.status_code)
    return {"pixels": MAX_ENVMAP_PIXELS, "upload_mb": round(len(data) / 2**20, 1), "status": sorted(codes),
            "import_median_s": round(statistics.median(imports), 2), "import_max_s": round(max(imports), 2),
            "queued_action_max_s": round(max(queued), 2), "download_max_s": round(max(downloads), 2)}


def _sigterm_mid(srv, request, after: float) -> dict:
    """SIGTERM to ``srv`` ``after`` seconds into ``request()`` (run in a thread): ``in_flight`` (the
    request had not been answered by then), ``stopped_s`` (until the server exited) and the
    request's ``answer`` (status, text) if it got one."""
    answers = []
    t = threading.Thread(target=lambda: answers.append(request()), daemon=True)
    t.start()
    time.sleep(after)
    busy = t.is_alive()
    t0 = time.monotonic()
    srv.proc.send_signal(signal.SIGTERM)
    srv.proc.wait(120)
    out = {"in_flight": busy, "stopped_s": round(time.monotonic() - t0, 2)}
    t.join(5)
    if answers:
        out["answer"] = [answers[0].status_code, answers[0].text[:120]]
    return out


def _sigterm_during_import(root: Path) -> dict:
    """SIGTERM 3 s into the import of a map at the size limit (in its decode / split / fit, before
    the session's lock): the seconds until the server has exited, and the import's answer."""
    data = _limit_map()
    srv = Server(root / "sessions-import", SCENE).start()
    try:
        http = httpx.Client(base_url=srv.url, timeout=300)
        sid = http.post("/api/sessions", json={"scene": SCENE}).json()["id"]
        _ready(http, sid)
        return _sigterm_mid(srv, lambda: http.post(f"/api/sessions/{sid}/lighting/envmap",
                                                   files={"file": ("limit.exr", data)}), 3.0)
    finally:
        srv.kill9()


def _worst_solve(scene_name: str = "builtin:statue", count: int = 642, n: int = MAX_STROKES) -> dict:
    """``n`` strokes (half diffuse, half specular: the specular ones add lobes up to the cap), as many
    of them as the session's painted-vertex limit allows (:data:`~ibrush.web.models.MAX_PAINTED_VERTICES`), each
    from its own camera on a circle round the model (every stroke a new view), a brush of 0.3 model
    radii through 3 random points the camera faces, solved cold by a ``count``-lobe solver under the
    action's deadline (:data:`~ibrush.web.app.ACTION_SECONDS`, as :meth:`ibrush.web.app.App.run`
    runs it): the seconds it took, and whether it was stopped. In-process, not through the server."""
    scene = load_scene(scene_name)
    V = scene.vertices.astype(np.float64)
    c = V.mean(0)
    R = float(np.linalg.norm(V - c, axis=1).max())
    rng = np.random.default_rng(0)
    strokes = []
    for k in range(n):
        a = 2 * np.pi * k / n
        eye = c + 3 * R * np.array([np.cos(a), 0.3, np.sin(a)])
        cam = replace(scene.camera, origin=tuple(eye), target=tuple(c))
        facing = V[(V - c) @ ((eye - c) / np.linalg.norm(eye - c)) > 0.3 * R]
        strokes.append(S.from_world_points(scene, facing[rng.choice(len(facing), 3)], rng.random(3),
                                           "specular" if k % 2 else "diffuse", camera=cam, radius=0.3 * R,
                                           id=f"s{k}"))
    # a session solves from at most MAX_PAINTED_VERTICES (an edit past it is refused before the solve)
    total = np.cumsum([s.n_vertices for s in strokes])
    strokes = strokes[:max(1, int(np.searchsorted(total, MAX_PAINTED_VERTICES, side="right")))]
    n = len(strokes)
    out = {"scene": scene_name, "lobes": count, "strokes": n, "vertices": len(V),
           "painted_vertex_limit": MAX_PAINTED_VERTICES,
           "painted_vertex_rows": int(sum(s.n_vertices for s in strokes)), "deadline_s": ACTION_SECONDS}
    t0 = time.monotonic()
    try:
        with deadline(ACTION_SECONDS, "the solve"):
            sol = Solver(scene, count=count).solve(strokes)
        out.update(stopped=False, timings={k: round(v, 2) for k, v in sol.timings.items()})
    except Cancelled:
        out["stopped"] = True
    out["seconds"] = round(time.monotonic() - t0, 2)
    return out


def run(repeats: int, only=None) -> dict:
    out = {"scene": SCENE}
    if only:
        root = Path(tempfile.mkdtemp(prefix="ibrush-bounded-"))
        if "import_sigterm" in only:
            out["import_sigterm"] = _sigterm_during_import(root)
        if "solve" in only:
            out["worst_solve"] = _worst_solve()
        out["ok"] = _ok(out)
        return out
    root = Path(tempfile.mkdtemp(prefix="ibrush-bounded-"))
    srv = Server(root / "sessions", SCENE).start()
    try:
        http = httpx.Client(base_url=srv.url, timeout=300)
        sid = http.post("/api/sessions", json={"scene": SCENE}).json()["id"]
        st = _ready(http, sid)
        scene = load_scene(SCENE)
        cam = from_request(st["camera"])
        o, d = cam.pixel_rays(np.array([0.5 * cam.width]), np.array([0.5 * cam.height]))
        p = surface_points(scene, o, d)[0][0]
        org, tgt = np.array(st["camera"]["origin"]), np.array(st["camera"]["target"])
        away = {**st["camera"], "target": (2 * org - tgt).tolist()}
        for apart in (1.0, 1e-6):
            q = surface_index(scene).closest_points([p + apart * np.array([1.0, 0, 0])])[0][0]
            times, codes = [], set()
            for _ in range(repeats):
                t0 = time.monotonic()
                r = http.post(f"/api/sessions/{sid}/strokes", json={
                    "brush": "diffuse", "color": {"srgb": [1, 0.2, 0.1]}, "radius": 20,
                    "points": [{"p": p.tolist()}, {"p": q.tolist()}], "camera": away})
                times.append(time.monotonic() - t0)
                codes.add(r.status_code)
            out[f"behind_camera_{apart:g}"] = {"status": sorted(codes), "median_s": round(statistics.median(times), 3),
                                               "max_s": round(max(times), 3)}
        out["map_at_limit"] = _map_at_limit(http, sid, repeats)
        out["sigterm"] = _sigterm_mid(srv, lambda: http.get(f"/api/sessions/{sid}/export/env.exr",
                                                            params={"height": 2048}), 2.0)
    finally:
        srv.kill9()
    out["import_sigterm"] = _sigterm_during_import(root)
    out["worst_solve"] = _worst_solve()
    out["ok"] = _ok(out)
    return out


def _ok(out: dict) -> bool:
    """Every target of the module docstring met, over the cases ``out`` holds."""
    ok = True
    if "map_at_limit" in out:
        m = out["map_at_limit"]
        ok &= bool(all(out[k]["status"] == [400] and out[k]["max_s"] < 1.0
                       for k in ("behind_camera_1", "behind_camera_1e-06"))
                   and m["status"] == [200] and m["queued_action_max_s"] < ACTION_SECONDS
                   and out["sigterm"]["in_flight"] and out["sigterm"]["stopped_s"] < 5.0)
    if "import_sigterm" in out:
        ok &= bool(out["import_sigterm"]["in_flight"] and out["import_sigterm"]["stopped_s"] < 5.0)
    if "worst_solve" in out:
        ok &= bool(not out["worst_solve"]["stopped"] and out["worst_solve"]["seconds"] < ACTION_SECONDS)
    return bool(ok)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--only", default="", help="comma-separated: import_sigterm, solve (default: every case)")
    args = ap.parse_args(argv)
    res = run(args.repeats, [x for x in args.only.split(",") if x])
    print(json.dumps(res, indent=1))
    return 0 if res["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
