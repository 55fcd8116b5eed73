"""Bounded work (issue 27), timed: how fast a stroke behind its camera is refused, and how soon
``ibrush serve`` stops on SIGTERM with an env-map export at the work budget in flight.

    python -m validation.bounded [--repeats 5]

Targets: the refusal within 1 s (it was a 500 MemoryError at points 1.0 apart, a 200 after 31 s with
the session locked at 1e-6 apart), the server stopped within 5 s of SIGTERM (it was not in 20 s).
Prints one JSON object (medians and maxima); exits 1 when a target is missed."""
from __future__ import annotations

import argparse
import json
import signal
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np

from ibrush.geometry.camera import from_request
from ibrush.geometry.raycast import surface_points
from ibrush.geometry.scene import load_scene
from ibrush.strokes.surface import surface_index
from validation.web_soak import Server

SCENE = "builtin:sphere"


def _ready(http, sid) -> dict:
    for _ in range(3000):
        st = http.get(f"/api/sessions/{sid}").json()
        if st.get("ready"):
            return st
        time.sleep(0.1)
    raise RuntimeError("the scene did not load")


def run(repeats: int) -> dict:
    out = {"scene": SCENE}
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
        answers = []
        t = threading.Thread(target=lambda: answers.append(
            http.get(f"/api/sessions/{sid}/export/env.exr", params={"height": 2048})), daemon=True)
        t.start()
        time.sleep(2.0)
        busy = t.is_alive()
        t0 = time.monotonic()
        srv.proc.send_signal(signal.SIGTERM)
        srv.proc.wait(60)
        out["sigterm"] = {"export_in_flight": busy, "stopped_s": round(time.monotonic() - t0, 2)}
        t.join(5)
        if answers:
            out["sigterm"]["answer"] = [answers[0].status_code, answers[0].text[:120]]
    finally:
        srv.kill9()
    out["ok"] = bool(all(out[k]["status"] == [400] and out[k]["max_s"] < 1.0
                         for k in ("behind_camera_1", "behind_camera_1e-06"))
                     and out["sigterm"]["export_in_flight"] and out["sigterm"]["stopped_s"] < 5.0)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    res = run(ap.parse_args(argv).repeats)
    print(json.dumps(res, indent=1))
    return 0 if res["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
