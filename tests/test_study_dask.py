"""The accuracy study on Dask: a two-worker LocalCluster gives the serial run's files byte for byte,
a worker killed mid-run changes nothing (and nothing finished is computed twice), a rerun with
everything in the store renders nothing, a rerun after losing one cell computes only that cell.

A tiny study (2 scenes x 2 settings, 24 x 24 pixels, 2 spp, coarse visibility) keeps it fast.
"""
from __future__ import annotations

import os
import signal
import sys
import threading
import time

import pytest

pytest.importorskip("distributed")
import cloudpickle  # noqa: E402
from distributed.diagnostics.plugin import WorkerPlugin  # noqa: E402

cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers need not import this test module

OUTPUTS = ("results.csv", "results.md", "error_vs_parameter.png", "compare_sphere.png", "compare_glossy_sphere.png")
TASKS = {"refs": 2, "visibility": 1, "cells": 4}


def tiny_study():
    from validation.studyfile import parse_study

    return parse_study({
        "study": {"kind": "accuracy", "scenes": ["sphere", "glossy_sphere"], "lightings": ["scene"], "seeds": [[1, 2]],
                  "spp": 2, "vertex_spp": 2, "resolution": [24, 24]},
        "settings": {"defaults": {"visibility_resolution": 8, "transfer_resolution": 4, "t_srbfs": 162},
                     "sweep": {"projection": ["least_squares", "direct"]}},
        "bounds": {"rel_rmse": 0.5, "sphere": {"rel_rmse": 0.01}},
    }, file="tiny.toml")


def _same(a, b):
    for f in OUTPUTS:
        assert (a / f).read_bytes() == (b / f).read_bytes(), f


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    from validation.study import run_study

    out = tmp_path_factory.mktemp("serial")
    rows, stats = run_study(tiny_study(), out, scheduler="serial", progress=False, log=None)
    assert stats.computed == TASKS
    return out, rows


@pytest.fixture(scope="module")
def client():
    from distributed import Client

    from validation.distributed import local_cluster

    cluster = local_cluster(2, dashboard=False)
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


class CountRenders(WorkerPlugin):
    """Worker plugin: counts every ``mitsuba.render`` call in each worker (reference images and the
    PRT images alike); ``validation.reference.RENDER_COUNTS`` counts the reference renders."""

    name = "count-renders"

    def setup(self, worker):
        install_counter()


def install_counter():
    from ibrush.core.backend import mitsuba

    mi = mitsuba()
    if getattr(mi.render, "_counted", False):
        return
    counts = {"render": 0}
    orig = mi.render

    def render(*a, **k):
        counts["render"] += 1
        return orig(*a, **k)

    render._counted = True
    render.counts = counts
    mi.render = render


def render_counts() -> dict:
    from ibrush.core.backend import mitsuba
    from validation.reference import RENDER_COUNTS

    return {"render": mitsuba().render.counts["render"], "image": RENDER_COUNTS["image"],
            "vertex": RENDER_COUNTS["vertex"]}


def test_tiny_study_shape(serial):
    out, rows = serial
    assert [(r["scene"], r["parameter"], r["value"]) for r in rows] == [
        ("sphere", "default", ""), ("sphere", "projection", "direct"),
        ("glossy_sphere", "default", ""), ("glossy_sphere", "projection", "direct")]
    assert rows[0]["bounds"].startswith("over: rel_rmse") and rows[2]["bounds"] == "ok"
    header = (out / "results.csv").read_text().splitlines()[0]
    assert "view_s" not in header and "view_s" in (out / "timings.csv").read_text().splitlines()[0]


def test_two_workers_equal_serial(serial, client, tmp_path):
    from validation.study import run_study

    rows, stats = run_study(tiny_study(), tmp_path, client=client, progress=False, log=None)
    assert stats.computed == TASKS and stats.n_workers == 2
    assert stats.scheduler == f"client {client.scheduler.address}"  # not run_study's default, "serial"
    assert rows == serial[1]
    _same(serial[0], tmp_path)


def run_killing_a_worker(run, client, store, first_kinds):
    """``run()`` in a thread; once an object of one of ``first_kinds`` is in ``store`` and a worker is busy with
    another task, SIGKILL that worker. Returns what ``run`` returned."""
    done = {}

    def go():
        try:
            done["result"] = run()
        except BaseException as exc:  # surfaced below
            done["error"] = exc

    th = threading.Thread(target=go)
    th.start()
    killed = None
    t_end = time.time() + 120
    while time.time() < t_end and killed is None and th.is_alive():
        busy = [w for w, keys in client.processing().items() if keys]
        if any(store.keys(k, "npz") for k in first_kinds):
            if busy:  # a result is in the store and a worker is in the middle of another task: kill it
                pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
                os.kill(pid, signal.SIGKILL)
                killed = busy[0]
        time.sleep(0.05)
    th.join(300)
    assert killed is not None, "the run finished before a worker could be killed"
    assert "error" not in done, done.get("error")
    return done["result"]


def test_killed_worker_same_result(serial, client, tmp_path):
    from validation.store import Store
    from validation.study import run_study

    rows, stats = run_killing_a_worker(lambda: run_study(tiny_study(), tmp_path, client=client, progress=False,
                                                         log=None), client, Store(tmp_path), ("refs", "visibility"))
    assert rows == serial[1]
    _same(serial[0], tmp_path)
    # every task finished exactly once (counted from the store's log, not from what the client heard):
    # a task lost with the killed worker found its result in the store when Dask ran it again
    assert stats.computed == TASKS and stats.repeated == []


def test_cached_rerun_renders_nothing(serial, client, tmp_path):
    from validation.store import Store
    from validation.study import build_tasks, run_study

    run_study(tiny_study(), tmp_path, client=client, progress=False, log=None)
    client.register_plugin(CountRenders())
    install_counter()
    before = client.run(render_counts)
    mine = render_counts()
    rows, stats = run_study(tiny_study(), tmp_path, client=client, progress=False, log=None)
    assert stats.computed == {} and stats.cached == TASKS
    assert client.run(render_counts) == before and render_counts() == mine
    _same(serial[0], tmp_path)
    # lose one cell: only that cell is computed again, from the stored reference and visibility
    cell = [t for t in build_tasks(tiny_study()) if t.is_cell][1]
    st = Store(tmp_path)
    st.fs.rm(st.path("cells", cell.key, "json"))
    rows, stats = run_study(tiny_study(), tmp_path, client=client, progress=False, log=None)
    assert stats.computed == {"cells": 1}
    after = client.run(render_counts)
    new = {k: sum(after[w][k] - before[w][k] for w in after) for k in ("render", "image", "vertex")}
    assert new == {"render": 1, "image": 0, "vertex": 0}  # the cell's PRT image only; references from the store
    _same(serial[0], tmp_path)


# --------------------------------------------------------------------------- the bases study (issue 24)
BASES_OUTPUTS = ("results.csv", "results.md")  # the figure plots error against the measured relighting time
BASES_TASKS = {"visibility": 1, "basesrefs": 1, "fits": 4, "basescells": 4}


def tiny_bases_study(map_path):
    """A glossy sphere under a 32-row sun and sky (``map_path``), 24 x 24 pixels, 2 spp, four bases."""
    from validation.bases import parse_bases_study

    return parse_bases_study({
        "study": {"kind": "bases", "scenes": ["glossy_sphere"], "maps": [str(map_path)], "spp": 2,
                  "resolution": [24, 24], "visibility_resolution": 32},
        "bases": {"sh": [2], "haar32": [12], "srbf": [42], "sg": [1]}}, file="tiny_bases.toml")


@pytest.fixture(scope="module")
def tiny_map(tmp_path_factory):
    from ibrush.io.images import write_exr
    from validation.sunsky import sunsky_latlong

    path = tmp_path_factory.mktemp("tinysky") / "tinysky.exr"
    write_exr(path, sunsky_latlong(32))
    return path


@pytest.fixture(scope="module")
def bases_serial(tmp_path_factory, tiny_map):
    from validation.bases import run_study

    out = tmp_path_factory.mktemp("bases_serial")
    rows, stats = run_study(tiny_bases_study(tiny_map), out, scheduler="serial", progress=False, log=None)
    assert stats.computed == BASES_TASKS
    return out, rows


def _same_bases(a, b):
    """The results byte for byte; results.md's last column (a measured relighting time, ms) aside."""
    def untimed(path):
        text = path.read_text()
        return text if path.suffix == ".csv" else "\n".join(
            line.rsplit("|", 2)[0] if line.startswith("| ") else line for line in text.splitlines())
    for f in BASES_OUTPUTS:
        assert untimed(a / f) == untimed(b / f), f
    assert (b / "error_glossy_sphere_tinysky.png").stat().st_size > 0


def test_bases_tiny_study_shape(bases_serial):
    out, rows = bases_serial
    assert [(r["scene"], r["map"], r["basis"], r["value"]) for r in rows] == [
        ("glossy_sphere", "tinysky", b, v) for b, v in (("sh", "2"), ("haar32", "12"), ("srbf", "42"), ("sg", "1"))]
    assert [r["terms"] for r in rows] == ["4", "12", "42", "1"]
    assert [r["transfer_floats"] for r in rows] == ["4", "6144", "42", "1"]
    for r in rows:
        for part in ("total", "lighting", "transfer"):
            assert 0 < float(r[f"{part}_object"]) < 10, (r["basis"], part)
        assert 0 < float(r["noise_original"]) < 1
    text = (out / "results.md").read_text()
    assert "### glossy_sphere / tinysky" in text and text.count("\n| sh | order 2 |") == 1
    total = 100 * float(rows[0]["total_object_noise_corrected"])  # the table across cases: one column here
    noise = 100 * float(rows[0]["noise_original"])
    assert f"\n| sh | 2 | {total:.2f} |\n" in text and f"\n| *reference noise* | | {noise:.2f} |\n" in text
    assert "relight_s" in (out / "timings.csv").read_text().splitlines()[0]


def test_bases_two_workers_equal_serial(bases_serial, tiny_map, client, tmp_path):
    from validation.bases import run_study

    rows, stats = run_study(tiny_bases_study(tiny_map), tmp_path, client=client, progress=False, log=None)
    assert stats.computed == BASES_TASKS and rows == bases_serial[1]
    assert stats.scheduler == f"client {client.scheduler.address}" and stats.n_workers == 2
    _same_bases(bases_serial[0], tmp_path)


def test_bases_killed_worker_same_result(bases_serial, tiny_map, client, tmp_path):
    from validation.bases import run_study
    from validation.store import Store

    rows, stats = run_killing_a_worker(lambda: run_study(tiny_bases_study(tiny_map), tmp_path, client=client,
                                                         progress=False, log=None),
                                       client, Store(tmp_path), ("visibility", "fits"))
    assert rows == bases_serial[1]
    _same_bases(bases_serial[0], tmp_path)
    assert stats.computed == BASES_TASKS and stats.repeated == []


def test_bases_lighting_alone_noise_correction():
    """The lighting alone is two Mitsuba images rendered with the same two seeds, so their noise is correlated:
    under a map scaled by 1.25 (the same samples, every pixel 1.25 times brighter) the corrected error is the
    analytic 25 %, where taking both images' own noises out in quadrature (the independent-noise rule) reads far
    less; two renders of the same map with other seeds correct to about 0."""
    import numpy as np

    from validation import metrics
    from validation.bases import _noise, lighting_error
    from validation.reference import render_reference
    from validation.studyscenes import build_scene, scene_spec
    from validation.sunsky import sunsky_latlong

    sc = build_scene(scene_spec("sphere", resolution=(24, 24)))
    img = sunsky_latlong(32)
    mask = None

    def renders(image, seeds):
        nonlocal mask
        r = render_reference(sc, image, spp=16, seeds=seeds)
        mask = metrics.object_mask(r.alpha) if mask is None else mask
        return np.stack([x[..., :3] for x in r.renders]).astype(np.float64)

    orig = renders(img, (1, 2))
    n_o = _noise(orig, mask)
    assert mask.sum() > 100 and 0.08 < n_o < 0.3, n_o  # noisy enough for the rule to matter

    scaled = renders(1.25 * img, (1, 2))
    e, n = lighting_error(scaled, orig, mask)
    assert e == pytest.approx(0.25, abs=2e-3)
    assert metrics.noise_corrected(e, n) == pytest.approx(0.25, abs=0.01)
    assert metrics.noise_corrected(e, np.hypot(n_o, _noise(scaled, mask))) < 0.2  # the rule this replaces

    other = renders(img, (3, 4))
    e, n = lighting_error(other, orig, mask)
    assert e > 1.2 * n_o and metrics.noise_corrected(e, n) < 0.35 * e
    assert lighting_error(orig, orig, mask) == (0.0, 0.0)


def _refused_in_one_line(main, cases, stem, capsys):
    """Each ``(study file text, expected)`` of ``cases``, written to ``stem<i>.toml`` and run by a study's
    ``main``: exit 2, one ``error: FILE ...`` line naming ``expected``, and no output folder made."""
    for i, (text, expected) in enumerate(cases):
        f = stem.with_name(f"{stem.name}{i}.toml")
        f.write_text(text)
        out = stem.with_name(f"out{stem.name}{i}")
        assert main(["--study", str(f), "--out", str(out), "--scheduler", "serial"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"error: {f}") and expected in err and len(err.splitlines()) == 1, err
        assert not out.exists()


def test_bases_study_file_errors(tmp_path, capsys):
    from validation.bases import main

    head = '[study]\nkind = "bases"\nscenes = ["sphere"]\nmaps = ["sunsky"]\n'
    cases = [
        (head + '[bases]\nsh = [20]\n', "field 'bases.sh[0]'"),
        (head + '[bases]\nhaar32 = ["1x"]\n', "field 'bases.haar32[0]'"),
        (head + '[bases]\nwavelets = [1]\n', "field 'bases.wavelets[0]'"),
        (head + 'visibility_resolution = 32\n[bases]\nhaar64 = ["1%"]\n', "field 'bases.haar64[0]'"),
        (head + 'seeds = [3, 3]\n[bases]\nsh = [2]\n', "field 'study.seeds'"),
        ('[study]\nkind = "bases"\nscenes = ["sphere"]\nmaps = ["warm_key_cool_fill"]\n[bases]\nsh = [2]\n',
         "field 'study.maps[0]'"),
        (head, "field 'bases'"),
    ]
    _refused_in_one_line(main, cases, tmp_path / "b", capsys)


def test_ibrush_study_bases_input_errors(tmp_path, capsys):
    from ibrush.cli import main

    for argv, expected in ((["--lighting", str(tmp_path / "none.exr")], "study.maps[0]"),
                           (["--scene", str(tmp_path / "none.ply")], "study.scenes[0]"),
                           (["--study", "validation/studies/bases.toml", "--scene", "statue"], "--study")):
        out = tmp_path / "out"
        assert main(["study", "bases", "--out", str(out), *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error:") and expected in err and len(err.splitlines()) == 1, err
        assert not out.exists()


def test_bases_builtin_study_file():
    from validation.bases import BUILTIN, SMALL, load_bases_study, small_study

    st = load_bases_study(BUILTIN)
    names = [b for b, _ in st.bases]
    assert set(names) == {"sh", "haar32", "haar64", "srbf", "sg", "sharp", "multiscale"}
    assert "sunsky" in [m.label for m in st.maps] and st.visibility_resolution == 64
    if len(st.maps) > 1:  # ../shared/data is there: the studio map and two web maps
        assert len(st.scenes) >= 3 and len(st.maps) >= 4 and "studio" in [m.label for m in st.maps]
    studio = load_bases_study(BUILTIN.parent / "bases_studio.toml")  # every setting, sharing the store's fits
    assert set(st.bases) <= set(studio.bases) and len(studio.bases) == 25 and studio.scenes == st.scenes
    small = small_study()
    assert [m.label for m in small.maps] == SMALL["maps"] and len(small.bases) == sum(map(len, SMALL["bases"].values()))


# --------------------------------------------------------------------------- study files, no rendering
def test_task_graph_adds_each_key_once_precomputations_first():
    from validation.distributed import Task, TaskGraph

    g = TaskGraph()
    ref, ref_again = Task("r", "refs", "npz", "m:f", {"n": 1}), Task("r", "refs", "npz", "m:f", {"n": 2})
    c1, c2 = Task("c1", "cells", "json", "m:f", {}, ("r",), is_cell=True), Task("c2", "cells", "json", "m:f", {},
                                                                               is_cell=True)
    assert [g.add(t) for t in (c1, ref, c2, ref_again, c1)] == ["c1", "r", "c2", "r", "c1"]
    tasks = g.tasks()
    assert [t.key for t in tasks] == ["r", "c1", "c2"] and tasks[0].spec == {"n": 1}  # the first one given is kept


def test_study_file_errors(tmp_path, capsys):
    from validation.study import main

    cases = [
        ('[study]\nscenes = ["sphere"]\nseeds = [[1, 1]]\n', "field 'study.seeds[0]'"),
        ('[study]\nscenes = ["nowhere.ply"]\n', "field 'study.scenes[0]'"),
        ('[study]\nscenes = ["sphere"]\n[settings.sweep]\nt_srbf = [162]\n', "field 'settings.sweep.t_srbf'"),
        ('[study]\nscenes = ["sphere"]\n[settings.sweep]\nprojection = ["fast"]\n', "field 'settings.sweep.projection[0]'"),
        ('[study]\nscenes = ["sphere"]\nlightings = ["nosuch"]\n', "field 'study.lightings[0]'"),
        ('[study]\nscenes = ["sphere"]\n[settings.sweep]\ntransfer_resolution = [16]\n'
         '[settings.defaults]\nvisibility_resolution = 8\n', "must divide"),
        ('[study]\nscenes = ["sphere"]\n[bounds]\nrel_rmse = "low"\n', "field 'bounds.rel_rmse'"),
        ('[study\n', "malformed TOML"),
    ]
    _refused_in_one_line(main, cases, tmp_path / "s", capsys)


def test_study_file_grid_and_builtin():
    from validation.studyfile import builtin, load_study, parse_study

    st = parse_study({"study": {"scenes": ["sphere"]},
                      "settings": {"mode": "grid", "sweep": {"t_srbfs": [162, 642], "l_srbfs": [162, 642]}}})
    cells = st.settings()
    assert len(cells) == 4 and [c[0] for c in cells].count("default") == 1
    assert sorted(c[1] for c in cells if c[0] == "grid") == ["l_srbfs=642", "t_srbfs=162", "t_srbfs=162,l_srbfs=642"]
    acc = load_study(builtin("accuracy"))
    assert acc.scenes == ["statue", "teapot", "gold_teapot"] and acc.spp == 1024
    assert len(acc.settings(True)) == 13 and len(acc.settings(False)) == 10  # 36 cells in all
    rec = load_study(builtin("recovery"))
    assert rec.kind == "recovery" and rec.ns == (5, 20, 100) and rec.repeats == (0, 1, 2)


def test_dashboard_unavailable_without_bokeh(monkeypatch):
    import importlib.util

    from validation import distributed

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: None if n == "bokeh" else real(n, *a))

    class FakeClient:
        dashboard_link = "http://127.0.0.1:8787/status"

    assert "unavailable" in distributed.dashboard_line(FakeClient())
    monkeypatch.setattr(importlib.util, "find_spec", real)
    assert distributed.dashboard_line(FakeClient()).endswith("http://127.0.0.1:8787/status")


def test_study_file_folder_of_maps(tmp_path):
    """A lighting-case folder is every .exr / .hdr map in it, sorted (the map catalogue, issue 21)."""
    from pathlib import Path

    import numpy as np

    from ibrush.core.errors import IbrushError
    from ibrush.io.images import write_exr
    from validation.studyfile import load_study, parse_study

    maps = tmp_path / "maps"
    maps.mkdir()
    for n in ("b.exr", "a.hdr.exr", "c.exr"):
        write_exr(maps / n, np.ones((8, 16, 3), np.float32))
    (maps / "notes.txt").write_text("not a map")
    st = parse_study({"study": {"scenes": ["sphere"], "lighting_cases": [{"folder": "maps"}, "sunsky"]}}, base=tmp_path)
    assert [c.label for c in st.lighting_cases] == ["a.hdr", "b", "c", "sunsky"]
    assert parse_study({"study": {"scenes": ["sphere"], "lighting_cases": [
        {"folder": "gone", "if_present": True}]}}, base=tmp_path).lighting_cases == []
    with pytest.raises(IbrushError, match="not a folder"):
        parse_study({"study": {"scenes": ["sphere"], "lighting_cases": [{"folder": "gone"}]}}, base=tmp_path)
    cat = load_study(Path(__file__).parents[1] / "validation" / "studies" / "maps.toml")
    assert cat.scenes == ["statue", "teapot"]


def test_map_catalogue_run_writes_its_table_and_contact_sheet(tmp_path):
    """A lighting-case folder run at vertex_spp = 0 (the map catalogue's settings; it divided by zero
    before) writes catalogue.md (what the split kept, PRT and the lighting alone against the original,
    the shadow region) and the contact sheet catalogue.png, one row per map."""
    import numpy as np
    from PIL import Image

    from ibrush.geometry import sphere
    from ibrush.io.images import write_exr
    from validation.study import run_study
    from validation.studyfile import parse_study

    maps = tmp_path / "maps"
    maps.mkdir()
    d = sphere.latlong_pixel_directions(32, 64)
    sun = np.exp(2000.0 * (d @ np.array([0.3, 0.8, 0.52]) / np.linalg.norm([0.3, 0.8, 0.52]) - 1.0))
    write_exr(maps / "sun.exr", (0.2 + 200.0 * sun[..., None] * np.ones(3)).astype(np.float32))
    write_exr(maps / "flat.exr", np.full((32, 64, 3), 0.5, np.float32))
    st = parse_study({"study": {"kind": "accuracy", "scenes": ["sphere"], "lightings": ["scene"],
                                "lighting_cases": [{"folder": "maps"}], "seeds": [[1, 2]], "spp": 2,
                                "vertex_spp": 0, "resolution": [16, 16]},
                      "settings": {"defaults": {"visibility_resolution": 8, "transfer_resolution": 4,
                                                "t_srbfs": 162}, "sweep": {}}}, base=tmp_path)
    out = tmp_path / "out"
    rows, _ = run_study(st, out, scheduler="serial", progress=False, log=None)
    assert [r["value"] for r in rows] == ["flat", "sun"]
    table = (out / "catalogue.md").read_text()
    lines = [ln for ln in table.splitlines() if ln.startswith("| flat") or ln.startswith("| sun")]
    assert len(lines) == 2 and "| flat | 0 + 0, 0.0 % |" in lines[0]
    assert lines[1].startswith("| sun |") and "0 + 0" not in lines[1]  # the sun is kept as a sharp light
    assert "sphere: the lighting alone" in table
    assert all(np.isfinite(float(r["original_rel_rmse"])) for r in rows)
    w, h = Image.open(out / "catalogue.png").size
    assert h > 100 and w > 2 * h  # two map rows of six panels
