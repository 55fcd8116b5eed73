"""Does dragging a stroke in the page keep its shape (issue 23)? ``ibrush serve MESH`` in a subprocess,
headless Chromium (Playwright) on the page; a straight stroke painted with the diffuse brush by a real mouse
drag across the model, selected and dragged with the select tool (real mouse events, the page's own
requests); the dragged polyline is compared with the original moved by the drag offset (the world
displacement of the grabbed point) by the discrete Fréchet distance, against the brush's world radius.

    python -m validation.drag_shape [--mesh ../shared/data/meshes/bun_zipper_res2.ply] [--out drag.png]

Prints the distance, the brush radius and their ratio (the target: at most 1)."""
from __future__ import annotations

import argparse
import json
import time
import urllib.request
from pathlib import Path

import numpy as np

from ibrush.web.bench import served_page
from validation.metrics import frechet

ROOT = Path(__file__).resolve().parents[1]
MESH = ROOT.parent / "shared" / "data" / "meshes" / "bun_zipper_res2.ply"


def _on_model(pg, x, y) -> bool:
    return bool(pg.evaluate(f"!!window.ibrushViewer.pick({x}, {y})"))


def _line(pg, box, frac_y: float, half: float, n: int):
    """``n`` client points of a horizontal line through the canvas centre column at ``frac_y`` of its
    height, ``half`` of the canvas width to each side, shortened until both ends are on the model."""
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] * frac_y
    ends = lambda h: _on_model(pg, cx - h * box["width"], cy) and _on_model(pg, cx + h * box["width"], cy)  # noqa: E731
    while half > 0.02 and not ends(half):
        half *= 0.85
    xs = np.linspace(cx - half * box["width"], cx + half * box["width"], n)
    pts = [(float(x), cy) for x in xs]
    assert all(_on_model(pg, x, y) for x, y in pts), "the line leaves the model"
    return pts


def _point(pg, x, y) -> np.ndarray:
    """The model's surface point under client position ``(x, y)`` (the page's own pick)."""
    p = pg.evaluate(f"(() => {{ const h = window.ibrushViewer.pick({x}, {y}); return h && h.point.toArray(); }})()")
    assert p is not None, f"nothing of the model under ({x:.0f}, {y:.0f})"
    return np.array(p)


def _drag(pg, points, pause=40):
    pg.mouse.move(*points[0])
    pg.mouse.down()
    for p in points[1:]:
        pg.mouse.move(*p, steps=2)
        pg.wait_for_timeout(pause)
    pg.mouse.up()


def _settle(pg, ms=800):
    pg.wait_for_function(f"performance.now() - window.ibrushStats.lastFrame > {ms}", timeout=120_000)
    pg.wait_for_timeout(200)


def _stroke(url, sid):
    with urllib.request.urlopen(f"{url}/api/sessions/{sid}", timeout=60) as r:
        (s,) = json.loads(r.read())["strokes"]
    return s


def _moved(pg, url, sid, before, moves, timeout: float = 300.0):
    """The stroke once every move request the page sent (``moves``: [sent, done]) has been answered."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if moves[0] and moves[1] == moves[0]:
            pg.wait_for_timeout(500)  # the throttle's queued last move starts right after the one before
            if moves[1] == moves[0]:
                s = _stroke(url, sid)
                assert s["points"] != before["points"], "the stroke did not move"
                return s
        pg.wait_for_timeout(250)
    raise AssertionError(f"the page's move requests did not finish in {timeout:g} s ({moves})")


def run(out=None, mesh=MESH, *, move=(0.0, 0.12), frac_y: float = 0.55, half: float = 0.08) -> dict:
    """Paint, select, drag (``move``: the drag in fractions of the canvas width / height), screenshot to
    ``out`` (before: ``out`` with ``_before``). Returns ``{"frechet", "radius" (the brush's world radius),
    "ratio", "shape" (the distance with the centroids aligned), "offset" (3,), "before" / "after" (polylines
    as the page has them), "grab" / "to" (the drag's surface points), "camera", "stroke", "errors"}``."""
    out = None if out is None else Path(out)
    with served_page(str(mesh), ready_timeout_ms=600_000) as (pg, url, errors):
        sid = pg.evaluate("window.ibrushApp.sid")
        box = pg.locator("#view3d").bounding_box()
        line = _line(pg, box, frac_y, half, 25)
        pg.keyboard.press("b")
        _drag(pg, line)
        pg.wait_for_function("window.ibrushApp.st.strokes.length === 1", timeout=120_000)
        _settle(pg)
        before = _stroke(url, sid)
        if out is not None:
            pg.screenshot(path=str(out.with_name(out.stem + "_before" + out.suffix)))
        # select it (a click on it), then drag it by its middle
        x, y = line[len(line) // 2]
        pg.keyboard.press("v")
        pg.mouse.click(x, y)
        pg.wait_for_function(f"window.ibrushApp.selected === {json.dumps(before['id'])}", timeout=30_000)
        _settle(pg)
        dx, dy = move[0] * box["width"], move[1] * box["height"]
        path = [(x + dx * k / 12, y + dy * k / 12) for k in range(13)]
        grab, to = (_point(pg, *q) for q in (path[0], path[-1]))
        camera = pg.evaluate("window.ibrushViewer.getCamera()")
        moves = [0, 0]
        is_move = lambda r: r.url.endswith("/move") and r.method == "POST"  # noqa: E731
        pg.on("request", lambda r: moves.__setitem__(0, moves[0] + is_move(r)))
        pg.on("requestfinished", lambda r: moves.__setitem__(1, moves[1] + is_move(r)))
        pg.on("requestfailed", lambda r: moves.__setitem__(1, moves[1] + is_move(r)))
        _drag(pg, path, pause=80)
        after = _moved(pg, url, sid, before, moves)
        _settle(pg)
        if out is not None:
            pg.screenshot(path=str(out))
    offset = to - grab
    P0, P1 = np.array(before["points"]), np.array(after["points"])
    d = frechet(P1, P0 + offset)
    shape = frechet(P1 - P1.mean(0), P0 - P0.mean(0))  # the shape alone: centroids on each other
    r = float(before["radius_world"])
    return {"frechet": d, "radius": r, "ratio": d / r, "shape": shape, "offset": offset.tolist(), "before": P0.tolist(),
            "after": P1.tolist(), "grab": grab.tolist(), "to": to.tolist(), "camera": camera,
            "stroke": before, "errors": errors}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mesh", default=str(MESH))
    ap.add_argument("--out", default=None, help="screenshot of the dragged stroke (PNG)")
    ap.add_argument("--json", default=None, help="write the result (polylines, grab, target, camera) here")
    a = ap.parse_args(argv)
    r = run(a.out, a.mesh)
    if a.json:
        Path(a.json).write_text(json.dumps(r))
    print(f"Frechet distance {r['frechet']:.4g} for a brush radius of {r['radius']:.4g} (ratio {r['ratio']:.2f}; "
          f"centroids aligned {r['shape']:.4g}); "
          f"offset {np.round(r['offset'], 4).tolist()}; page errors: {len(r['errors'])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
