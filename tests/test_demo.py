"""``ibrush demo`` (ibrush/commands/demo.py) at a tiny size: the strokes are solved, compared with
Mitsuba and exported, and the figure is the three panels it claims."""
import json

import numpy as np
import pytest
from PIL import Image

from ibrush.commands.demo import run_demo
from validation.refcache import ReferenceCache


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    cache = ReferenceCache(str(out / "refs"))
    return out, run_demo(out / "out", size=40, spp=16, env_height=16, blender=False, cache=cache), cache


def test_the_demo_writes_the_figure_env_map_and_exports(demo):
    root, s, _ = demo
    out = root / "out"
    for name in ("demo.png", "demo_env.exr", "demo.json", "demo_export/mitsuba/scene.xml",
                 "demo_export/model.glb", "demo_export/env.exr"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert not (out / "demo_export" / "scene.blend").exists()  # blender=False
    assert json.loads((out / "demo.json").read_text())["rel_rmse"] == s["rel_rmse"]
    assert s["n_strokes"] == 5 and s["solver"] == "multiscale" and s["n_lights"] >= 162


def test_the_figure_is_prt_mitsuba_and_error_side_by_side(demo):
    root, s, _ = demo
    fig = np.asarray(Image.open(root / "out" / "demo.png").convert("RGB"))
    assert fig.shape == (40, 3 * 40, 3)
    prt, ref, err = fig[:, :40], fig[:, 40:80], fig[:, 80:]
    # PRT and Mitsuba show the same statue under the same lighting: close, yet not the same image
    assert 0 < np.abs(prt.astype(int) - ref.astype(int)).mean() < 40
    # the error panel is a colour map, not a copy of either render: grey (0.55) off the object
    assert (np.abs(err.astype(int) - 140) <= 1).all(axis=-1).any()
    assert np.abs(err.astype(int) - ref.astype(int)).mean() > 20


def test_the_summary_error_is_a_number_within_bound(demo):
    _, s, _ = demo
    # at 40 px and 2 x 16 spp the reference noise dominates; the noise-corrected error is the engine's
    assert np.isfinite(s["rel_rmse"]) and 0 < s["rel_rmse"] < 0.25
    assert np.isfinite(s["noise"]) and s["noise"] > 0
    assert s["rel_rmse_noise_corrected"] < 0.10
    assert set(s["steps"]) == {"engine", "solve", "validate", "figure", "export"}
    assert s["seconds"] > 0 and s["cpu_seconds"] > 0


def test_a_second_run_renders_no_reference(demo):
    root, s, cache = demo
    misses, hits = cache.stats["misses"], cache.stats["hits"]
    s2 = run_demo(root / "again", size=40, spp=16, env_height=16, blender=False, cache=cache)
    assert cache.stats["misses"] == misses and cache.stats["hits"] > hits
    assert s2["noise"] == s["noise"]  # the same reference, read back
