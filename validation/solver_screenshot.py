"""Screenshots of the web app's *Solver* menu (docs/img/web-solver-paper.png, web-solver-multiscale.png):
``ibrush serve statue`` in a subprocess, headless Chromium (Playwright) on the page; 48 small strokes on
the ground around the statue painted through the API into the page's own session -- dark where the
statue's shadow falls under a sun 35 degrees up behind it (found by ray casting toward it), bright elsewhere --,
a screenshot with the paper's solver, then the real *Solver* menu set to "multiscale" and a second one.

    python -m validation.solver_screenshot [--out docs/img]
"""
from __future__ import annotations

import argparse
import json
import urllib.request
from pathlib import Path

import numpy as np

from ibrush.geometry.raycast import first_hits
from ibrush.geometry.scene import load_scene
from ibrush.web.bench import served_page

ROOT = Path(__file__).resolve().parents[1]
SUN = np.array([np.cos(np.radians(35)) * np.cos(np.radians(225)), np.sin(np.radians(35)),
                np.cos(np.radians(35)) * np.sin(np.radians(225))])   # behind-left: the shadow falls toward the camera


def _post(url, body):
    req = urllib.request.Request(url, json.dumps(body).encode(), {"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=300) as r:
        return json.loads(r.read())


def ground_points(n: int = 48, seed: int = 3):
    """``(points (n, 3), in_shadow (n,) bool)``: ground points of the statue scene around the statue
    that the scene camera sees, and whether the statue hides the sun from them (half each)."""
    sc = load_scene("statue")
    rng = np.random.default_rng(seed)
    P = np.stack([rng.uniform(-2.6, 2.6, 6000), np.full(6000, 1e-4), rng.uniform(-2.6, 2.6, 6000)], 1)
    P = P[np.linalg.norm(P[:, [0, 2]], axis=1) > 0.45]
    eye = np.asarray(sc.camera.origin, np.float64)
    d = P - eye
    dist = np.linalg.norm(d, axis=1)
    t, _ = first_hits(sc, np.repeat(eye[None], len(P), 0), d / dist[:, None])
    P = P[np.abs(t - dist) < 1e-3 * sc.bbox_diagonal()]
    ts, _ = first_hits(sc, P + 1e-3 * SUN, np.repeat(SUN[None], len(P), 0))
    shadow = np.isfinite(ts) & (ts < 1e3)
    k = n // 2
    sh, lit = np.nonzero(shadow)[0], np.nonzero(~shadow)[0]
    pick = np.concatenate([rng.choice(sh, min(k, len(sh)), replace=False), rng.choice(lit, n - min(k, len(sh)),
                                                                                     replace=False)])
    return P[pick], shadow[pick]


def run(out_dir) -> dict:
    """Paint, screenshot (paper), choose multiscale in the page, screenshot; returns ``{"states": the
    page's state after each, "errors": page errors}``."""

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    pts, shadow = ground_points()
    result = {"states": []}
    with served_page("statue", ready_timeout_ms=300_000) as (pg, url, errors):
        sid = pg.evaluate("window.ibrushApp.sid")
        cam = pg.evaluate("JSON.parse(JSON.stringify(window.ibrushApp.st.camera))")
        api = f"{url}/api/sessions/{sid}"
        for p, sh in zip(pts, shadow):
            c = (0.3, 0.3, 0.36) if sh else (0.95, 0.85, 0.7)
            _post(api + "/strokes", {"brush": "diffuse", "color": {"srgb": list(c)}, "radius": 5,
                                     "points": [{"p": [float(x) for x in p]}], "camera": cam})
        pg.wait_for_function(f"window.ibrushApp.st.strokes.length === {len(pts)}", timeout=120_000)
        for name in ("paper", "multiscale"):
            if name == "multiscale":
                pg.select_option("#solver", "multiscale")
                pg.wait_for_function("window.ibrushApp.st.solver === 'multiscale' && "
                                     "(window.ibrushApp.st.undo || []).some(l => l.startsWith('solver multiscale'))",
                                     timeout=300_000)
            pg.wait_for_timeout(1500)
            pg.click("#auto-exposure")
            pg.wait_for_timeout(2500)
            pg.screenshot(path=str(out_dir / f"web-solver-{name}.png"))
            result["states"].append(pg.evaluate("JSON.parse(JSON.stringify(window.ibrushApp.st))"))
        result["lobe_count_text"] = pg.evaluate("document.getElementById('lobe-count').textContent")
        result["errors"] = errors
    return result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "img"))
    a = ap.parse_args(argv)
    r = run(a.out)
    for st in r["states"]:
        res = [s.get("residual") for s in st["strokes"] if s.get("residual") is not None]
        print(st["solver"], st["lighting"], f"median stroke residual {100 * np.median(res):.1f} %")
    print(r["lobe_count_text"], r["errors"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
