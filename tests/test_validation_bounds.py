"""CI error bounds: the PRT engine against Mitsuba ``direct`` (issue 4, DESIGN.md "what error means").

Small scenes (validation/scenes.py: 2.5-3.5k vertices, 128 x 128), the engine's default settings.
Each reference is rendered twice with explicit seeds; the measured relative RMSE *includes* the
reference's own noise (it is not subtracted), and the spp are chosen so that noise is at most
about a third of the bound (asserted too):

=================================  ======  ==========  ======================
scene                              bound   ref. spp    reference noise
=================================  ======  ==========  ======================
unoccluded diffuse sphere           3 %    2 x 2048    ~1.0 %
diffuse statue on a plane           6 %    2 x 512     ~1.7 %
glossy teapot (roughplastic 0.3)   10 %    2 x 256     ~2.4 %
gold teapot (roughconductor 0.3)   10 %    2 x 256     ~2.7 %
=================================  ======  ==========  ======================

plus the shadow-ratio check on the statue, the highlight check on a glossy sphere, and
paint -> solve -> Mitsuba on the diffuse statue: every consistent stroke's color within
CIEDE2000 3 of its painted target.
"""
from __future__ import annotations

import functools

import numpy as np
import pytest

from validation import checks, metrics
from validation.reference import render_reference
from validation.scenes import scene_lighting, small_scene

pytestmark = pytest.mark.slow


@functools.lru_cache(maxsize=None)
def _measure(name, spp):
    from ibrush.pipeline import engine_for, render_prt

    sc = small_scene(name)
    L = scene_lighting(name)
    eng = engine_for(sc, progress=False)
    prt = render_prt(sc, L, sc.camera, engine=eng, spp=16)
    ref = render_reference(sc, L, sc.camera, spp=spp, seeds=(1, 2))
    obj = metrics.object_mask(ref.alpha, prt.alpha)
    ref.measure_noise(obj)
    e = metrics.rel_rmse(prt.rgb, ref.rgb, obj)
    print(f"{name}: object-pixel relRMSE {e:.4f} (reference noise {ref.noise:.4f}, {obj.sum()} px)")
    return sc, L, prt, ref, obj, e


@pytest.mark.parametrize("name,spp,bound", [
    ("sphere", 2048, 0.03),
    ("statue", 512, 0.06),
    ("teapot", 256, 0.10),
    ("gold_teapot", 256, 0.10),
])
def test_object_pixel_error_bound(name, spp, bound):
    sc, L, prt, ref, obj, e = _measure(name, spp)
    assert obj.sum() > 2500
    assert ref.noise < bound / 2.5, "the reference is too noisy for this bound"
    assert e <= bound, f"{name}: object-pixel relRMSE {e:.2%} > {bound:.0%} (reference noise {ref.noise:.2%})"


def test_statue_shadow_ratio_matches():
    sc, L, prt, ref, obj, e = _measure("statue", 512)
    geo = metrics.pixel_geometry(sc, sc.camera)
    blocked = metrics.blocked_light(sc, L, geo)
    plane = [p.name for p in sc.parts].index("plane")
    c = checks.shadow_ratio_check(prt.rgb, ref.rgb, geo, blocked, obj, plane)
    print(c)
    assert c["shadow_pixels"] > 100 and c["surround_pixels"] > 30
    assert c["ratio_ref"] < 0.8  # there is a shadow to compare
    assert c["passed"], c


def test_glossy_highlight_matches():
    sc, L, prt, ref, obj, e = _measure("glossy_sphere", 256)
    c = checks.highlight_check(prt.rgb, ref.rgb, obj)
    print(c)
    assert c["passed"], c


def test_paint_solve_mitsuba_strokes_within_ciede2000_3():
    """Strokes painted with the colors Mitsuba renders under a known lighting; solve; render the
    solution with Mitsuba: every consistent stroke is within CIEDE2000 3 of its painted color."""
    pytest.importorskip("ibrush.solve")
    from ibrush.pipeline import engine_for
    from ibrush.render import auto_tonemap
    from validation.recovery import paint_from_target, recover, sample_pixels

    sc = small_scene("statue")
    L = scene_lighting("statue")
    eng = engine_for(sc, progress=False)
    target = render_reference(sc, L, sc.camera, spp=256, seeds=(1, 2))
    obj = metrics.object_mask(target.alpha)
    tm = auto_tonemap(target.rgb, obj.astype(np.float32))
    strokes = paint_from_target(sc, sc.camera, L, sample_pixels(obj, 20, np.random.default_rng(3)), spp=512)
    assert len(strokes) >= 18
    rec = recover(sc, sc.camera, target, obj, strokes, tm, engine=eng, spp=64, stroke_spp=512)
    n = rec.numbers
    print(n)
    assert n["n_consistent"] >= 0.8 * len(strokes)
    assert n["stroke_max_delta_e"] <= 3.0, n


def test_buried_fill_reduces_error():
    """ibrush.transfer.buried_fill_operator: pixels on triangles with a buried vertex get closer
    to Mitsuba, and the whole image too (measured: statue 26 % -> 20 % on those pixels)."""
    from ibrush.pipeline import render_prt
    from ibrush.transfer import TransferEngine
    from ibrush.visibility import compute_visibility

    sc, L, prt, ref, obj, e_on = _measure("statue", 512)
    eng = TransferEngine(sc, compute_visibility(sc, 32, progress=False), fill_buried=False)
    off = render_prt(sc, L, sc.camera, engine=eng, spp=16)
    geo = metrics.pixel_geometry(sc, sc.camera)
    aff = np.zeros_like(obj)
    aff[geo.hit] = eng.buried[sc.faces[geo.face[geo.hit]]].any(1)
    aff &= obj
    e_off = metrics.rel_rmse(off.rgb, ref.rgb, obj)
    a_on, a_off = metrics.rel_rmse(prt.rgb, ref.rgb, aff), metrics.rel_rmse(off.rgb, ref.rgb, aff)
    print(f"statue relRMSE {e_off:.4f} -> {e_on:.4f}; on {aff.sum()} affected pixels {a_off:.4f} -> {a_on:.4f}")
    assert aff.sum() > 50
    assert a_on < 0.9 * a_off and e_on < e_off
