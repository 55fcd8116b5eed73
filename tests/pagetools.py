"""Driving the web app's page in the browser tests (headless Chromium through Playwright): the
``ibrush serve`` process they restart, and what they read from and do on the page. The fixtures
(``server``, ``browser``, ``context``, ``page``) are in conftest.py."""
from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from ibrush.web.bench import PAGE_READY, start_server

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results" / "web"
SCENE = "sphere"  # scenes/sphere.toml: 2,562 vertices, diffuse, sky lighting


class Server:
    """``ibrush serve SCENE`` in a subprocess on a fixed port, so that it can be killed and restarted
    (:func:`ibrush.web.bench.start_server`)."""

    def __init__(self, sessions: Path, port: int):
        self.sessions, self.port = sessions, port
        self.url = f"http://127.0.0.1:{port}"
        self.proc = None
        self.log = sessions.parent / "serve.log"

    def start(self):
        self.proc = start_server(SCENE, self.port, self.sessions, self.log, timeout=60)

    def kill(self):
        """SIGKILL, as a crash would (nothing is flushed)."""
        if self.proc and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)

    def api(self, method, path, body=None):
        import urllib.request

        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.url + path, data=data, method=method,
                                     headers={"Content-Type": "application/json"})
        with urllib.request.urlopen(req, timeout=60) as r:
            raw = r.read()
            return json.loads(raw) if r.headers.get("content-type", "").startswith("application/json") else raw


def wait_page_ready(pg, timeout=180_000):
    """Until the page has drawn its session's first frame and the session is on the full visibility
    (not the coarse cast a scene with none stored opens on first: what a test measures then stays)."""
    pg.wait_for_function(PAGE_READY, timeout=timeout)
    pg.wait_for_timeout(300)


def shot(pg, name) -> np.ndarray:
    """Screenshot to results/web/<name>.png; returns the pixels (H, W, 3) uint8."""
    from PIL import Image

    png = pg.screenshot(path=str(RESULTS / f"{name}.png"))
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int32)


def state(pg) -> dict:
    return pg.evaluate("JSON.parse(JSON.stringify(window.ibrushApp.st))")


def sid(pg) -> str:
    return pg.evaluate("window.ibrushApp.sid")


def client_xy(pg, xyz):
    return pg.evaluate(f"window.ibrushViewer.clientOf({list(map(float, xyz))})")[:2]


def frames(pg) -> int:
    return pg.evaluate("window.ibrushStats.frames")


def wait_frames(pg, n0, timeout=20_000):
    pg.wait_for_function(f"window.ibrushStats.frames > {n0}", timeout=timeout)


def settle(pg, ms=700):
    """Wait until every throttled request of the page (a drag's updates, its last one included) has
    been answered, then until no radiance frame has arrived for ``ms`` (the server has caught up; on
    a loaded machine the last answer can take longer than ``ms``)."""
    pg.evaluate("window.ibrushApp && window.ibrushApp.idle ? window.ibrushApp.idle() : null")
    pg.wait_for_function(f"performance.now() - window.ibrushStats.lastFrame > {ms}", timeout=30_000)
    pg.wait_for_timeout(150)


def patch(img, x, y, r=3):
    x, y = int(round(x)), int(round(y))
    return img[y - r:y + r + 1, x - r:x + r + 1].reshape(-1, 3).mean(0)


def front_point(st):
    """The sphere's surface point facing the camera (the model's centre on screen)."""
    o = np.array(st["camera"]["origin"])
    return o / np.linalg.norm(o) * 1.0


def lighting(server, session_id):
    from ibrush.lighting.model import Lighting

    return Lighting.from_dict(server.api("GET", f"/api/sessions/{session_id}/lighting"))


def set_color(pg, hexcolor):
    pg.fill("#hex", hexcolor)
    pg.press("#hex", "Enter")


def drag(pg, points, steps=2, pause=30):
    points = [(float(x), float(y)) for x, y in points]
    pg.mouse.move(*points[0])
    pg.mouse.down()
    for p in points[1:]:
        pg.mouse.move(*p, steps=steps)
        pg.wait_for_timeout(pause)
    pg.mouse.up()
