"""The page's shadow maps on their own (``ibrush serve statue`` in headless Chromium, Playwright):
what each shadow-mapped sun darkens, and what a lighting change costs with and without them.

    python -m validation.page_shadows [--frames 3] [--rounds 5]

The suns are handed to the viewer directly (``viewer.setSuns``) with an unshadowed radiance of 0.6
``max(n . l, 0)`` on every vertex facing them and ``I = 0``, so each one's shadow is the map's alone,
independent of the server's per-vertex visibility; the page shades ``U`` at the pixel from the power,
0.6 over the parts' mean Lambertian BRDF (green), so that is ``U`` on a part of that BRDF. Prints one
JSON object (see :func:`run`).
"""
from __future__ import annotations

import argparse
import json

import imageio.v3 as iio
import numpy as np

from ibrush.web.bench import served_page

#: two suns (toward them, angular radius): a small one from the upper right, a wider one from the left
SUNS = (((0.45, 0.62, 0.55), 0.0047), ((-0.7, 0.55, 0.3), 0.026))

_SET_SUNS = """(suns) => {
  const v = window.ibrushViewer, n = v.normals, N = n.length / 3, rows = v.partRows;
  let f = 0;
  for (let i = 0; i < rows.length; i += 4) f += rows[i + 1] / (rows.length / 4);
  const power = 0.6 / (f || 1);
  v.setSuns(suns.map(([d, r]) => {
    const l = Math.hypot(...d), U = new Float32Array(3 * N);
    for (let i = 0; i < N; i++) {
      const c = Math.max((n[3 * i] * d[0] + n[3 * i + 1] * d[1] + n[3 * i + 2] * d[2]) / l, 0) * 0.6;
      U[3 * i] = c; U[3 * i + 1] = c; U[3 * i + 2] = c;
    }
    return { dir: d.map((x) => x / l), radius: r, power: [power, power, power], U, I: new Float32Array(3 * N) };
  }));
  return v.nextFrame();
}"""

# a lighting change as the page makes it: a new radiance (and, with suns, their U and I) uploaded and
# drawn; gl.readPixels waits for the draw to finish. Milliseconds per change, median of `frames`.
_TIME_CHANGES = """async ([frames, moveSuns]) => {
  const v = window.ibrushViewer, gl = v.renderer.getContext(), px = new Uint8Array(4);
  const rad = Float32Array.from(v.radiance), suns = v.suns, out = [];
  for (let f = 0; f < frames; f++) {
    const t0 = performance.now();
    for (let i = 0; i < rad.length; i++) rad[i] *= (f % 2 ? 1.01 : 0.99);
    v.setRadiance(rad);
    if (suns.length) v.setSuns(suns.map((s) => ({ ...s, dir: moveSuns ? s.dir.map((x, i) => x + (i === 0 ? 1e-3 * (f + 1) : 0)) : s.dir })));
    await v.nextFrame();
    gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);
    out.push(performance.now() - t0);
  }
  out.sort((a, b) => a - b);
  return out[Math.floor(out.length / 2)];
}"""


def view_luminance(pg) -> np.ndarray:
    """The 3-D view as the page shows it after its next frame, ``(h, w)`` luminance of the 8-bit sRGB
    pixels."""
    pg.evaluate("window.ibrushViewer.nextFrame()")
    pg.wait_for_timeout(300)
    rgb = iio.imread(pg.locator("#view3d").screenshot(), extension=".png")[..., :3].astype(np.float64)
    return rgb @ np.array([0.2126, 0.7152, 0.0722])


def shadow_check(pg, umbra: float = 20.0, margin_px: int = 8, with_mask: bool = False) -> dict:
    """The viewer's shadow maps against none: the view drawn as it is (``A``) and with the depth bias
    so large that nothing is shadowed (``B``); ``D = B - A`` is what the maps darken, in 8-bit levels.
    ``cast``: the fraction of the view's pixels darkened by more than ``umbra`` levels (a cast shadow
    is there); ``acne``: the fraction darkened by 3 levels or more farther than ``margin_px`` from any
    such pixel (self-shadowing on lit surfaces: stripes, speckles; ``A`` is drawn again after ``B`` and
    the pair retaken, up to 5 times, until the lighting held still between them); ``acne_max``: the largest
    darkening there; ``penumbra_px``: pixels darkened by 3 to ``umbra`` levels per pixel darkened by
    more (the penumbra's share); with ``with_mask`` also ``"darkened"``: ``D >= 3`` ``(h, w)``."""
    from scipy.ndimage import binary_dilation

    v = "window.ibrushViewer"
    bias = pg.evaluate(f"{v}.uniforms.uShadowBias.value")
    for _ in range(5):  # A and B must be drawn under the same lighting: a radiance frame that lands
        a = view_luminance(pg)  # between them (a late solve under load) would read as acne
        pg.evaluate(f"{v}.uniforms.uShadowBias.value = 1.0")
        b = view_luminance(pg)
        pg.evaluate(f"{v}.uniforms.uShadowBias.value = {bias}")
        if (np.abs(view_luminance(pg) - a) >= 3).mean() < 1e-4:
            break
    d = b - a
    dark = d > umbra
    far = ~binary_dilation(dark, iterations=margin_px)
    out = {"cast": float(dark.mean()), "acne": float(((d >= 3) & far).mean()),
           "acne_max": float(d[far].max(initial=0.0)),
           "penumbra_px": float(((d >= 3) & ~dark).sum() / max(dark.sum(), 1))}
    if with_mask:
        out["darkened"] = d >= 3
    return out


#: the timed configurations: (name, suns, whether they move every change)
TIMED = (("per_vertex", (), False), ("one_sun", SUNS[:1], False), ("two_suns", SUNS, False),
         ("four_suns", SUNS * 2, False), ("four_suns_moving", SUNS * 2, True),
         ("six_suns", SUNS * 3, False), ("six_suns_moving", SUNS * 3, True), ("eight_suns", SUNS * 4, False),
         ("sixteen_suns", SUNS * 8, False))


def run(frames: int = 3, rounds: int = 5, timings: bool = True) -> dict:
    """``{"cast", "acne", "penumbra_px"}``: :func:`shadow_check`'s, per sun of :data:`SUNS` alone;
    ``"both"``: the fraction of the view darkened by >= 3 levels with both suns on, ``"union"``: the
    fraction either darkens so alone; with ``timings``: ``"ms"`` ``{"per_vertex", "one_sun", "two_suns",
    "four_suns", "four_suns_moving", "six_suns", "six_suns_moving", "eight_suns", "sixteen_suns"}`` (six: as many as the multi-scale solve's fine lobes
    make parts on the statue; sixteen: the atlas's 4 x 4 tiles, a region's parts), a lighting change, median ms (``frames`` per round, ``rounds``
    rounds interleaved) and ``"ratio_to_per_vertex"``, the median over rounds of each one's ratio to the
    per-vertex draw of the same round; ``"software_gl"``, ``"errors"``."""
    out: dict = {"cast": [], "acne": [], "penumbra_px": []}
    with served_page("statue", ready_timeout_ms=300_000) as (pg, _url, errors):
        dark = []
        for s in SUNS:
            pg.evaluate(_SET_SUNS, [[list(d), r] for d, r in [s]])
            c = shadow_check(pg, with_mask=True)
            for key in ("cast", "acne", "penumbra_px"):
                out[key].append(c[key])
            dark.append(c["darkened"])
        pg.evaluate(_SET_SUNS, [[list(d), r] for d, r in SUNS])
        out["both"] = float(shadow_check(pg, with_mask=True)["darkened"].mean())
        out["union"] = float((dark[0] | dark[1]).mean())
        ms = {name: [] for name, _, _ in TIMED}
        for _ in range(rounds if timings else 0):   # interleaved: the machine's load drifts between configurations
            for name, suns, move in TIMED:
                pg.evaluate(_SET_SUNS, [[list(d), r] for d, r in suns])
                pg.evaluate(_TIME_CHANGES, [1, move])   # warm-up (and the maps of a new direction)
                ms[name].append(pg.evaluate(_TIME_CHANGES, [frames, move]))
        if timings:
            out["ratio_to_per_vertex"] = {k: float(np.median(np.array(v) / np.array(ms["per_vertex"])))
                                          for k, v in ms.items()}
            out["ms"] = {k: float(np.median(v)) for k, v in ms.items()}
        out["software_gl"] = pg.evaluate("window.ibrushViewer.software")
        out["errors"] = list(errors)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=5)
    a = ap.parse_args(argv)
    print(json.dumps(run(a.frames, a.rounds)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
