"""Screenshot of the web app's key-light tool (docs/img/web-keylight.png): ``ibrush serve statue`` in a
subprocess, headless Chromium (Playwright) on the page; lit and shadow strokes painted through the API
into the page's own session (ground points next to the statue); the sixth stroke, a mid-grey one in the
shadow that brightness alone would put on the lit side, is marked as shadow with its button in the stroke
list (two real clicks: automatic -> lit -> shadow), then the real "Key light" button clicked.

    python -m validation.keylight_screenshot [--out docs/img/web-keylight.png]
"""
from __future__ import annotations

import argparse
import json
import urllib.request
from pathlib import Path

from ibrush.web.bench import served_page
from validation.page_shadows import shadow_check

ROOT = Path(__file__).resolve().parents[1]
#: the strokes painted before the button: (ground point, sRGB); two dark ones where the statue's shadow
#: falls, three bright ones in the open, the sixth mid-grey in the shadow (marked as shadow below)
STROKES = (((0.35, 0.0, -0.35), (0.2, 0.2, 0.24)), ((-0.45, 0.0, -0.15), (0.2, 0.2, 0.24)),
           ((1.4, 0.0, 1.0), (0.95, 0.85, 0.7)), ((-1.3, 0.0, 1.2), (0.95, 0.85, 0.7)),
           ((0.6, 0.0, 1.5), (0.95, 0.85, 0.7)), ((-0.05, 0.0, -0.55), (0.8, 0.78, 0.75)))


def _post(url, body):
    req = urllib.request.Request(url, json.dumps(body).encode(), {"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=300) as r:
        return json.loads(r.read())


def run(out) -> dict:
    """Paint, mark, press the button, screenshot to ``out``; returns ``{"lighting": the session's lighting
    JSON after the key light, "toast": the page's message, "viewer_sun": the viewer's shadow-mapped
    suns ``{on: how many, dir: the first's}``, "errors": page errors, "request": the body the page posted to /lighting/keylight,
    "marked": the marked stroke's id, "roles": the key buttons' roles before and after marking,
    "shadow": :func:`validation.page_shadows.shadow_check`}``."""

    result = {}
    with served_page("statue", ready_timeout_ms=300_000) as (pg, url, errors):
        sid = pg.evaluate("window.ibrushApp.sid")
        cam = pg.evaluate("JSON.parse(JSON.stringify(window.ibrushApp.st.camera))")
        api = f"{url}/api/sessions/{sid}"
        for p, c in STROKES:
            _post(api + "/strokes", {"brush": "diffuse", "color": {"srgb": list(c)}, "radius": 14,
                                     "points": [{"p": list(p)}], "camera": cam})
        pg.wait_for_function("window.ibrushApp.st.strokes.length === 6", timeout=60_000)
        marked = pg.evaluate("window.ibrushApp.st.strokes[5].id")
        key = f'#stroke-list li[data-id="{marked}"] button.key'
        pg.wait_for_selector(key, timeout=60_000)
        roles = [pg.get_attribute(key, "data-role") + "/" + pg.get_attribute(key, "data-marked")]
        for _ in range(2):
            pg.click(key)
            roles.append(pg.get_attribute(key, "data-role") + "/" + pg.get_attribute(key, "data-marked"))
        result["marked"], result["roles"] = marked, roles
        sent = []
        pg.on("request", lambda r: sent.append(r.post_data_json) if r.url.endswith("/lighting/keylight") else None)
        pg.click("#keylight-button")
        pg.wait_for_function("(window.ibrushApp.st.undo || []).some(l => l.startsWith('key light'))", timeout=300_000)
        # the toast lives 3.8 s: read it as soon as it shows (a software rasteriser under load is slow
        # to draw the frames between here and the screenshot)
        pg.wait_for_function("document.body.innerText.includes('° up')", timeout=60_000)
        toast = pg.evaluate("document.body.innerText")
        pg.wait_for_timeout(1000)
        pg.click("#auto-exposure")
        pg.wait_for_timeout(2000)
        pg.screenshot(path=str(out))
        result["toast"] = toast
        # the viewer's shadow-mapped sun (docs/sharp-lights.md): on, along the key light
        result["viewer_sun"] = pg.evaluate(
            "({on: window.ibrushViewer.uniforms.uSunCount.value, dir: window.ibrushViewer.sun && "
            "Array.from(window.ibrushViewer.sun.dir)})")
        result["shadow"] = shadow_check(pg)
        with urllib.request.urlopen(api + "/lighting", timeout=60) as r:
            result["lighting"] = json.loads(r.read())
        result["errors"] = errors
        result["request"] = sent[0] if sent else None
    return result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "img" / "web-keylight.png"))
    a = ap.parse_args(argv)
    run(a.out)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
