"""A study of PRT approximations: SH, Haar, free Gaussians, SRBFs and ibrush's own on the same engine, against Mitsuba.

``python -m validation.bases [--study FILE.toml] [--out results/bases] [--scheduler local | serial | tcp://...]
[--store URL]``; the reader's entry point is ``ibrush study bases --out DIR`` (a small version,
:data:`SMALL`). The built-in study is ``validation/studies/bases.toml``.

Every basis (:mod:`ibrush.lighting.bases`, :mod:`ibrush.solver.mapfit`) is fitted to the same map and relit by
the same engine: the same visibility cast (6 x 64^2 by default, one per scene), the same Mitsuba-tabulated BRDF, vertices,
camera and rasterisation of the vertex radiance (:func:`ibrush.engine.images.render_vertex_colors`):

* SH, Haar, free Gaussians: ``I_x = sum_k colour_k sum_j t_kxj l_j`` with ``t = approximation.project`` of the
  engine's transfer samples (:meth:`~ibrush.engine.transfer.TransferEngine.transfer_samples`: BRDF x visibility
  x cosine x solid angle, view-dependent for glossy parts) on a cube map of :data:`LINEAR_TRANSFER_RESOLUTION`
  (Haar: its own ``N``); vertices facing away from the camera get 0;
* the SRBF family (uniform SRBFs, the sharp-light split, the multi-scale dictionary): the engine's own path,
  :func:`ibrush.engine.pipeline.render_prt` (T-SRBF projection at the engine's defaults, sharp lights by their
  ray-cast quadrature with per-pixel shadows).

Every basis's PRT image is rendered at :data:`PRT_SPP` camera samples per pixel (the SRBF family's shadow rays
are Monte Carlo).

The error, decomposed (each an object-pixel relative RMSE, also over the cast-shadow and highlight pixels):

* ``total``: PRT against Mitsuba ``direct`` under the **original** map;
* ``lighting``: Mitsuba under the basis's approximation of the map against Mitsuba under the original (what the
  approximation alone loses: SH and Haar maps hold negative radiance, so Mitsuba renders their positive and
  negative parts and the difference is taken; rendering is linear in the map);
* ``transfer``: PRT against Mitsuba under the same approximation (what the transfer projection, its cube-map
  quadrature and the per-vertex interpolation lose).

Every Mitsuba image is two renders of explicit seeds; ``noise`` is the averaged image's own relative RMSE
(``||r1 - r2|| / (2 ||r||)``), stated per row, and each error is also given noise-corrected
(``sqrt(e^2 - noise^2)``). For ``lighting`` both images are rendered with the same two seeds, so their noise is
correlated (the same camera and BSDF samples, emitter samples warped by similar maps) and the sum of the two
images' noises does not apply: its noise is that of the per-seed difference, ``||d1 - d2|| / (2 ||r||)`` with
``d_i = approximation_i - original_i`` (:func:`lighting_error`; the two seeds' differences are independent
whatever the correlation within a seed). The original map's references are
rendered once per scene and map and cached by content (the store's reference cache,
:class:`ibrush.core.store.ContentStore`); the fits once per map and basis (shared by the scenes).

Outputs (identical for the same study file however it was scheduled): ``results.csv`` (one row per scene,
map, basis and setting), ``results.md`` (the median and largest error of every setting over the cases, the
total of every setting in every case, then a table per scene and map), ``error_<scene>_<map>.png`` (log-log
error against terms kept, transfer floats per vertex and relighting time; every basis a curve, solid: total,
dashed: the lighting alone, dotted: the original reference's noise). Times (``timings.csv``) are wall-clock on
whatever ran them.
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
from importlib.metadata import version
from pathlib import Path

import numpy as np

from ibrush.core.cache import atomic_write, memoize
from ibrush.core.errors import IbrushError, read_user_toml
from ibrush.engine.images import render_vertex_colors
from ibrush.engine.pipeline import render_prt
from ibrush.engine.transfer import TransferEngine
from ibrush.lighting.bases import catalog
from ibrush.lighting.bases.lobes import LobeApproximation
from ibrush.lighting.envmap import load_envmap
from ibrush.solver.mapfit import MultiscaleBasis

from . import metrics
from . import studyscenes as cases
from .distributed import Task, TaskGraph, add_run_arguments, run_graph, summary_line
from .reference import ENV_HEIGHT, render_reference
from .scenes import SCENES
from .store import Store, content_key
from .study import _f, _fmt, _mitsuba_version, _savefig, _write_csv
from .studyfile import STUDIES, _err, _lighting, _scene

#: the built-in study file
BUILTIN = STUDIES / "bases.toml"
#: visibility cast of every scene (texels per cube face side): the Haar 6 x 64^2 transfer needs 64
VISIBILITY_RESOLUTION = 64
#: cube-map resolution of the SH and Gaussian transfer (and of Haar at 32)
LINEAR_TRANSFER_RESOLUTION = 32
#: the engine settings of the SRBF family (ibrush's defaults)
SRBF_ENGINE = {"t_count": 642, "transfer_resolution": 8, "projection": "least_squares"}
#: vertices per block of transfer samples (a 6 x 64^2 block of 256 vertices is 25 MB per colour component)
BLOCK = 256
#: revision of a basis's fit, part of its store key: bumped when the fit changes (2: the free Gaussians fitted to
#: the blurred map, the multi-scale fit scaled to the map's power)
FIT_REVISION = {"sg": 2, "multiscale": 2}
#: what ``ibrush study bases`` runs: one scene and map, a few settings of every basis (under 5 minutes on 2 cores)
SMALL = {"scenes": ["statue"], "maps": ["sunsky"], "spp": 64, "resolution": [96, 96], "visibility_resolution": 32,
         "bases": {"sh": [2, 4, 8], "haar32": ["0.1%", "1%"], "srbf": [162], "sg": [1, 5], "sharp": [162],
                   "multiscale": [1]}}
#: camera samples per pixel of every basis's PRT image (:func:`ibrush.engine.pipeline.render_prt`,
#: :func:`ibrush.engine.images.render_vertex_colors`; the engine's interactive default is 4). The SRBF family's
#: sharp lights are shadowed at the pixel with Monte Carlo shadow rays (16 per camera sample for a region), so
#: its image has noise of its own that the study's noise correction (Mitsuba's) does not take out: the
#: multi-scale fit's fine region spans half the sphere with almost all of the map's power, and at 4 its image
#: noise was 8.3 % of the object (44 % of the shadow region; statue / studio), at 64 1.2 % (6 %). Every basis
#: gets the same camera samples, so that only the approximation differs.
PRT_SPP = 64
#: revision of a cell's computation, part of its store key (2: the lighting alone's noise from the per-seed
#: difference, :func:`lighting_error`)
CELL_REVISION = 2
REGIONS = ("object", "shadow", "highlight")
PARTS = ("total", "lighting", "transfer")
KEY_COLUMNS = ["scene", "map", "basis", "value"]
COLUMNS = (KEY_COLUMNS + ["setting", "terms", "transfer_floats"]
           + [f"{p}_{r}" for r in REGIONS for p in PARTS]
           + [f"{p}_{r}_noise_corrected" for r in REGIONS for p in PARTS]
           + ["noise_original", "noise_approximation", "noise_lighting", "shadow_pixels", "highlight_pixels", "spp"])
TIMING_COLUMNS = KEY_COLUMNS + ["fit_s", "project_s", "relight_s", "cell_s"]


# --------------------------------------------------------------------------- the study file
@dataclass
class BasesStudy:
    """A validated bases study (``validation/studies/bases.toml``): scenes (specs as the accuracy study takes
    them), maps (:class:`~validation.studyfile.LightingSpec`: env maps or ``"sunsky"``), bases ``[(name, value)]``
    in file order, two seeds, samples per pixel of each render, optional camera resolution."""

    name: str
    scenes: list
    maps: list
    bases: list
    seeds: tuple = (1, 2)
    spp: int = 256
    resolution: tuple | None = None
    #: the one visibility cast per scene (texels per cube-face side); Haar on 6 x N^2 needs N to divide it
    visibility_resolution: int = VISIBILITY_RESOLUTION
    file: str = ""
    labels: dict = field(default_factory=dict)  # scene spec -> short name


def parse_bases_study(d: dict, file: str = "<study>", base: Path | None = None) -> BasesStudy:
    """A :class:`BasesStudy` from parsed TOML (paths relative to ``base``); every mistake names its field."""
    base = Path(base) if base is not None else Path.cwd()
    unknown = set(d) - {"study", "bases"}
    if unknown:
        raise _err("unknown table (known: study, bases)", file, sorted(unknown)[0])
    s = d.get("study")
    if not isinstance(s, dict) or s.get("kind", "bases") != "bases":
        raise _err("missing [study] table with kind = \"bases\"", file, "study")
    known = {"kind", "name", "scenes", "maps", "seeds", "spp", "resolution", "visibility_resolution"}
    for k in s:
        if k not in known:
            raise _err(f"unknown field (known: {', '.join(sorted(known))})", file, f"study.{k}")
    scenes = s.get("scenes")
    if not isinstance(scenes, list) or not scenes:
        raise _err("expected a non-empty list", file, "study.scenes")
    specs, labels = [], {}
    for i, v in enumerate(scenes):
        if isinstance(v, dict):
            if set(v) - {"file", "if_present"} or "file" not in v:
                raise _err("a scene table takes 'file' and optionally 'if_present'", file, f"study.scenes[{i}]")
            p = Path(v["file"]) if Path(v["file"]).is_absolute() else base / v["file"]
            if v.get("if_present") and (not p.exists() or not _mesh_present(p)):
                continue
            v = v["file"]
        sp = _scene(v, base, file, f"study.scenes[{i}]")
        specs.append(sp)
        labels[sp] = Path(sp).stem if sp not in SCENES and not sp.startswith("builtin:") else sp
    maps = []
    for i, v in enumerate(s.get("maps") or []):
        m = _lighting(v, base, file, f"study.maps[{i}]")
        if m is not None and not (m.spec == "sunsky" or m.spec.lower().endswith((".exr", ".hdr"))):
            raise _err("a map is an env map (.exr/.hdr) or \"sunsky\"", file, f"study.maps[{i}]")
        if m is not None:
            maps.append(m)
    if not maps:
        raise _err("no map (every entry was if_present and missing, or none given)", file, "study.maps")
    seeds = s.get("seeds", [1, 2])
    if (not isinstance(seeds, list) or len(seeds) != 2 or any(isinstance(x, bool) or not isinstance(x, int)
                                                             for x in seeds) or seeds[0] == seeds[1]):
        raise _err(f"expected two different integer seeds, got {seeds!r}", file, "study.seeds")
    spp = s.get("spp", 256)
    if isinstance(spp, bool) or not isinstance(spp, int) or spp < 1:
        raise _err(f"expected an integer >= 1, got {spp!r}", file, "study.spp")
    res = s.get("resolution")
    if res is not None:
        if (not isinstance(res, list) or len(res) != 2
                or any(isinstance(x, bool) or not isinstance(x, int) or x < 8 for x in res)):
            raise _err(f"expected [width, height] of at least 8, got {res!r}", file, "study.resolution")
        res = tuple(res)
    vres = s.get("visibility_resolution", VISIBILITY_RESOLUTION)
    if isinstance(vres, bool) or not isinstance(vres, int) or vres < 1 or vres % LINEAR_TRANSFER_RESOLUTION:
        raise _err(f"expected a multiple of {LINEAR_TRANSFER_RESOLUTION}, got {vres!r}", file,
                   "study.visibility_resolution")
    b = d.get("bases")
    if not isinstance(b, dict) or not b:
        raise _err("missing [bases] table (basis name = list of settings)", file, "bases")
    bases = []
    for name, values in b.items():
        if not isinstance(values, list) or not values:
            raise _err("expected a non-empty list of settings", file, f"bases.{name}")
        for j, v in enumerate(values):
            try:
                basis = make_basis(name, v)
            except ValueError as exc:
                raise _err(str(exc), file, f"bases.{name}[{j}]") from None
            if getattr(basis, "n", None) and name.startswith("haar") and vres % basis.n:
                raise _err(f"Haar on 6 x {basis.n}^2 needs a visibility resolution it divides (the study's is "
                           f"{vres})", file, f"bases.{name}[{j}]")
            bases.append((name, v))
    return BasesStudy(str(s.get("name", Path(file).stem)), specs, maps, bases, tuple(seeds), spp, res, vres,
                      str(file), labels)


def _mesh_present(scene_file: Path) -> bool:
    """Does a scene file's mesh file exist (a scan under ``../shared/data`` may be missing)?"""
    try:
        d = read_user_toml(scene_file, "scene")
    except IbrushError:
        return False
    f = (d.get("mesh") or {}).get("file")
    return f is None or (scene_file.parent / f).exists()


def load_bases_study(path) -> BasesStudy:
    path = Path(path)
    return parse_bases_study(read_user_toml(path, "study"), file=str(path), base=path.resolve().parent)


def make_basis(name: str, value):
    """:func:`ibrush.lighting.bases.catalog.make`, plus ``multiscale`` (value: the price of its power, ``mu``
    relative to :data:`ibrush.solver.mapfit.MAP_MU`; 1 = the default)."""
    if name == "multiscale":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            raise ValueError(f"multiscale: expected a positive factor of the default price, got {value!r}")
        return MultiscaleBasis(mu=MultiscaleBasis.mu * float(value))
    return catalog.make(name, value)


@memoize(8)
def map_image(spec: str) -> np.ndarray:
    """The map ``(H, 2H, 3)`` float32 of a study map (``"sunsky"`` or an ``.exr`` / ``.hdr`` file), read by
    the library's loading rule (:func:`ibrush.lighting.envmap.load_envmap`: the web maps' lossy ringing
    clamped to 0, a map with too much negative power refused); the clean map is the study's original.
    (Not ``mi.Bitmap``: in a Dask worker process it hung before reading a byte.)"""
    if spec == "sunsky":
        return cases.original_image(spec)
    return load_envmap(spec)


# --------------------------------------------------------------------------- the graph
def _image_key(spec: str) -> str:
    return content_key({}, map_image(spec).astype(np.float32))


def build_tasks(study: BasesStudy) -> list:
    """References (one per scene and map), visibility casts (one per scene), fits (one per map and basis), then
    the cells in row order (scene, map, basis)."""
    graph = TaskGraph()
    add = graph.add
    for name in study.scenes:
        sspec = cases.scene_spec(name, resolution=study.resolution)
        sc = cases.build_scene(sspec)
        sdesc = cases.scene_description(sc)
        vres = study.visibility_resolution
        vkey = add(Task(cases.visibility_key(sc, vres), "visibility", "npz", "validation.studyscenes:visibility_task",
                        {"scene": sspec, "resolution": vres}, (), f"visibility {name}"))
        for m in study.maps:
            ikey = _image_key(m.spec)
            rkey = add(Task(content_key({"what": "bases reference", "scene": sdesc, "image": ikey, "spp": study.spp,
                                         "seeds": list(study.seeds), "mitsuba": _mitsuba_version()}),
                            "basesrefs", "npz", "validation.bases:reference_task",
                            {"scene": sspec, "image": m.spec, "spp": study.spp, "seeds": list(study.seeds)}, (),
                            f"reference {study.labels.get(name, name)} / {m.label}"))
            for bname, value in study.bases:
                fdesc = {"what": "basis fit", "image": ikey, "basis": bname, "value": value, "ibrush": version("ibrush")}
                if bname in FIT_REVISION:
                    fdesc["revision"] = FIT_REVISION[bname]
                fkey = add(Task(content_key(fdesc),
                                "fits", "npz", "validation.bases:fit_task",
                                {"image": m.spec, "basis": bname, "value": value}, (), f"fit {m.label} {bname}={value}"))
                row = {"scene": study.labels.get(name, name), "map": m.label, "basis": bname, "value": str(value)}
                ckey = content_key({"what": "bases cell", "ref": rkey, "vis": vkey, "fit": fkey, "row": row,
                                    "revision": CELL_REVISION, "image_spp": PRT_SPP})
                add(Task(ckey, "basescells", "json", "validation.bases:cell_task",
                         {"scene": sspec, "image": m.spec, "row": row, "ref": rkey, "vis": vkey, "fit": fkey,
                          "spp": study.spp, "seeds": list(study.seeds), "image_spp": PRT_SPP},
                         (rkey, vkey, fkey), f"{row['scene']} / {m.label} / {bname}={value}", True))
    return graph.tasks()


# --------------------------------------------------------------------------- tasks
def reference_task(store, task) -> dict:
    """Mitsuba ``direct`` under the original map (two seeds; through the store's reference cache) and the
    blocked light of each pixel (the shadow region), stored as ``basesrefs/<key>.npz``."""
    s = task.spec
    sc = cases.build_scene(s["scene"])
    img = map_image(s["image"])
    ref = render_reference(sc, img, spp=s["spp"], seeds=tuple(s["seeds"]))
    geo = metrics.pixel_geometry(sc, sc.camera)
    blocked = metrics.blocked_light(sc, img, geo)
    store.put_npz("basesrefs", task.key, r1=ref.renders[0].astype(np.float32), r2=ref.renders[1].astype(np.float32),
                  blocked=np.asarray(blocked, np.float32), seconds=np.array(ref.seconds))
    return {}


def fit_task(store, task) -> dict:
    """One basis fitted to one map, its state stored as ``fits/<key>.npz`` (with the fit's seconds)."""
    s = task.spec
    img = map_image(s["image"])
    t0 = time.perf_counter()
    ap = make_basis(s["basis"], s["value"]).fit(img)
    st = ap.state()
    store.put_npz("fits", task.key, seconds=np.array(time.perf_counter() - t0),
                  **{f"state_{k}": np.asarray(v) for k, v in st.items()})
    return {}


def load_fit(store, key):
    z = store.get_npz("fits", key)
    return catalog.from_state({k[6:]: v for k, v in z.items() if k.startswith("state_")}), float(z["seconds"])


@memoize(4, key=lambda store, vkey, sspec, resolution, srbf: (vkey, repr(sspec), resolution, srbf))
def _engine(store, vkey, sspec, resolution, srbf):
    sc = cases.build_scene(sspec)
    vis, _ = cases.load_visibility(store, vkey, sc)
    if srbf:
        return TransferEngine(sc, vis, **SRBF_ENGINE)
    return TransferEngine(sc, vis, transfer_resolution=int(resolution), projection="direct", t_count=162)


def linear_radiance(engine, ap, eye) -> tuple[np.ndarray, float, float]:
    """Per-vertex radiance ``(n, 3)`` of a non-SRBF approximation toward ``eye`` (module docstring), the
    seconds of the transfer projection and of one relighting (``sum_j t_j l_j`` for every vertex and
    component, the median of 5)."""
    n = engine.scene.n_vertices
    front, colors = engine.front_and_colors(eye)
    fidx = np.nonzero(front)[0]
    T = None
    t_proj = 0.0
    for a in range(0, len(fidx), BLOCK):
        rows = fidx[a:a + BLOCK]
        samples, _, _ = engine.transfer_samples(eye, rows)
        t0 = time.perf_counter()
        blk = np.stack([ap.project(samples[k], engine.dirs, engine.solid_angles) for k in range(len(samples))])
        t_proj += time.perf_counter() - t0
        if T is None:
            T = np.zeros((blk.shape[0], len(fidx), blk.shape[2]), np.float32)
        T[:, a:a + len(rows)] = blk
    coeffs = np.asarray(ap.coeffs, np.float32)
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        out = np.zeros((len(fidx), 3), np.float32)
        for k in range(T.shape[0]):
            out += colors[k, fidx] * (T[k] @ coeffs)
        times.append(time.perf_counter() - t0)
    I = np.zeros((n, 3), np.float32)
    I[fidx] = out
    return I, t_proj, float(np.median(times))


def _approximation_renders(sc, ap, spp, seeds):
    """The two single-seed renders ``(2, H, W, 3)`` float64 of Mitsuba under the approximation (positive part
    minus negative part for a map with negative radiance) and the alpha of the first."""
    env = ap.environment(ENV_HEIGHT)
    if isinstance(env, np.ndarray) and (env < 0).any():
        parts = [(1.0, np.maximum(env, 0.0)), (-1.0, np.maximum(-env, 0.0))]
    else:
        parts = [(1.0, env)]
    out, alpha = 0.0, None
    for sign, e in parts:
        r = render_reference(sc, e, spp=spp, seeds=seeds)
        out = out + sign * np.stack([x[..., :3] for x in r.renders]).astype(np.float64)
        alpha = r.alpha if alpha is None else alpha
    return out, alpha


def _noise(r, mask, ref=None) -> float:
    """``||r1 - r2|| / (2 ||(ref1 + ref2) / 2||)`` over ``mask``: the averaged image's relative noise, relative to
    the averaged ``ref`` (default ``r`` itself). ``r``, ``ref``: ``(2, H, W, 3)``, one image per seed."""
    a, b = r[0][mask], r[1][mask]
    ref = r if ref is None else ref
    den = np.linalg.norm(0.5 * (ref[0][mask] + ref[1][mask]))
    return float(np.linalg.norm(a - b) / (2 * den)) if den > 0 else float("nan")


def lighting_error(apx, orig, mask) -> tuple[float, float]:
    """The lighting alone: ``(relative RMSE of the averaged approximation's render against the averaged
    original's, its noise)`` over ``mask``. ``apx``, ``orig``: ``(2, H, W, 3)``, the two seeds' renders, seed
    ``i`` of both made with the same seed. The noise is the per-seed difference's
    (``||d1 - d2|| / (2 ||(orig1 + orig2) / 2||)``, ``d_i = apx_i - orig_i``): right whether the two images' noise
    is correlated (same seeds) or not, where adding both images' own noises in quadrature assumes it is not."""
    e = metrics.rel_rmse(apx.mean(0), orig.mean(0), mask)
    return e, _noise(apx - orig, mask, orig)


def cell_task(store, task) -> dict:
    """One row: one basis on one scene and map, its error decomposed (module docstring)."""
    s = task.spec
    sc = cases.build_scene(s["scene"])
    seeds = tuple(s["seeds"])
    z = store.get_npz("basesrefs", s["ref"])
    orig = np.stack([z["r1"][..., :3], z["r2"][..., :3]]).astype(np.float64)
    ref_rgb, ref_alpha = orig.mean(0), 0.5 * (z["r1"][..., 3] + z["r2"][..., 3])
    ap, t_fit = load_fit(store, s["fit"])
    apx, _ = _approximation_renders(sc, ap, s["spp"], seeds)
    apx_rgb = apx.mean(0)
    eye = np.array(sc.camera.origin, float)
    if isinstance(ap, LobeApproximation):
        eng = _engine(store, s["vis"], s["scene"], SRBF_ENGINE["transfer_resolution"], True)
        L = ap.lighting
        t0 = time.perf_counter()
        view = eng.view(eye, L.centres, L.bandwidths)
        t_proj = time.perf_counter() - t0
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            view.radiance(L.coeffs)
            times.append(time.perf_counter() - t0)
        t_relight = float(np.median(times))
        r = render_prt(sc, L, engine=eng, spp=s["image_spp"])
        prt_rgb, prt_alpha = r.rgb, r.alpha
    else:
        res = ap.transfer_resolution or LINEAR_TRANSFER_RESOLUTION
        eng = _engine(store, s["vis"], s["scene"], res, False)
        I, t_proj, t_relight = linear_radiance(eng, ap, eye)
        prt_rgb, prt_alpha = render_vertex_colors(sc, I, sc.camera, spp=s["image_spp"])
    obj = metrics.object_mask(ref_alpha, prt_alpha)
    masks = {"object": obj, "shadow": metrics.shadow_mask(z["blocked"], obj),
             "highlight": metrics.highlight_mask(ref_rgb, obj)}
    row = dict(s["row"], setting=ap.setting, terms=ap.terms, transfer_floats=ap.transfer_floats, spp=s["spp"],
               shadow_pixels=int(masks["shadow"].sum()), highlight_pixels=int(masks["highlight"].sum()))
    for reg, m in masks.items():
        if not m.any():
            continue
        n_o, n_a = _noise(orig, m), _noise(apx, m)
        errs = {"total": (metrics.rel_rmse(prt_rgb, ref_rgb, m), n_o), "lighting": lighting_error(apx, orig, m),
                "transfer": (metrics.rel_rmse(prt_rgb, apx_rgb, m), n_a)}
        for p, (e, n) in errs.items():
            row[f"{p}_{reg}"] = e
            row[f"{p}_{reg}_noise_corrected"] = metrics.noise_corrected(e, n)
        if reg == "object":
            row["noise_original"], row["noise_approximation"] = n_o, n_a
            row["noise_lighting"] = errs["lighting"][1]
    timings = dict(s["row"], fit_s=t_fit, project_s=t_proj, relight_s=t_relight)
    store.put_json("basescells", task.key, {"row": row, "timings": timings})
    return {}


# --------------------------------------------------------------------------- running and outputs


def run_study(study: BasesStudy, out, *, store=None, scheduler="serial", n_workers=None, progress=True,
              log=print, client=None) -> tuple[list, object]:
    """Run (or resume) ``study`` into ``out``; returns ``(rows, RunStats)``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    st = Store(store or out)
    tasks = build_tasks(study)
    stats = run_graph(tasks, st, scheduler=scheduler, n_workers=n_workers, progress=progress, desc="bases study",
                      log=log, client=client)
    rows, timings = [], []
    for t in tasks:
        if t.is_cell:
            c = st.get_json("basescells", t.key)
            rows.append({k: _fmt(c["row"].get(k)) for k in COLUMNS})
            tm = dict(c["timings"], cell_s=stats.seconds.get(t.key, float("nan")))
            timings.append({k: _fmt(tm.get(k)) for k in TIMING_COLUMNS})
    write_outputs(out, rows, timings, study)
    return rows, stats



def _pct(x) -> str:
    return "–" if not np.isfinite(x) else f"{100 * x:.2f}"


def _cases(rows) -> list:
    return list(dict.fromkeys((r["scene"], r["map"]) for r in rows))


def markdown(rows, timings=None, study=None) -> str:
    """One table per scene and map: a row per basis and setting (errors in %, noise-corrected in brackets)."""
    tm = {tuple(t[k] for k in KEY_COLUMNS): t for t in (timings or [])}
    spp = rows[0]["spp"] if rows else "?"
    lines = [f"Errors are object-pixel relative RMSE in % against Mitsuba `direct` (2 x {spp} spp), noise-corrected "
             "in brackets; *total*: PRT vs Mitsuba under the original map, *lighting*: Mitsuba under the "
             "approximation vs under the original, *transfer*: PRT vs Mitsuba under the approximation; "
             "*noise*: the original reference's / the approximation's own noise / the noise of their per-seed "
             "difference (what *lighting* is corrected by: both are rendered with the same seeds). Storage: "
             "transfer floats per vertex and colour component; relight: one lighting change over all vertices "
             "(ms, rough).", ""]
    for sc, mp in _cases(rows):
        lines += [f"### {sc} / {mp}", "",
                  "| basis | setting | terms | storage | total | lighting | transfer | shadow total | "
                  "highlight total | noise | relight ms |", "|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            if (r["scene"], r["map"]) != (sc, mp):
                continue
            t = tm.get(tuple(r[k] for k in KEY_COLUMNS), {})

            def cell(p, reg="object"):
                return f"{_pct(_f(r, f'{p}_{reg}'))} ({_pct(_f(r, f'{p}_{reg}_noise_corrected'))})"

            lines.append(f"| {r['basis']} | {r['setting']} | {r['terms']} | {r['transfer_floats']} | {cell('total')} | "
                         f"{cell('lighting')} | {cell('transfer')} | {cell('total', 'shadow')} | "
                         f"{cell('total', 'highlight')} | {_pct(_f(r, 'noise_original'))} / "
                         f"{_pct(_f(r, 'noise_approximation'))} / {_pct(_f(r, 'noise_lighting'))} | "
                         f"{1e3 * _f(t, 'relight_s'):.3g} |")
        lines.append("")
    return "\n".join(lines)


def summary_markdown(rows) -> str:
    """One row per basis and setting: the median and the largest noise-corrected error over every scene and map
    (object pixels: total, lighting alone, transfer; the cast-shadow and highlight pixels: total)."""
    keys = list(dict.fromkeys((r["basis"], r["value"]) for r in rows))
    n_cases = len(_cases(rows))
    lines = [f"### Over all {n_cases} scene / map cases", "",
             "Noise-corrected object-pixel relRMSE in %, median (largest) over the cases.", "",
             "| basis | setting | terms (median) | storage | total | lighting | transfer | shadow total | "
             "highlight total |", "|---|---|---|---|---|---|---|---|---|"]
    for b, v in keys:
        rs = [r for r in rows if (r["basis"], r["value"]) == (b, v)]

        def stat(col):
            x = np.array([_f(r, col) for r in rs])
            x = x[np.isfinite(x)]
            return "–" if not len(x) else f"{100 * np.median(x):.2f} ({100 * x.max():.2f})"

        terms = np.median([_f(r, "terms") for r in rs])
        lines.append(f"| {b} | {v} | {terms:.0f} | {rs[0]['transfer_floats']} | "
                     f"{stat('total_object_noise_corrected')} | {stat('lighting_object_noise_corrected')} | "
                     f"{stat('transfer_object_noise_corrected')} | {stat('total_shadow_noise_corrected')} | "
                     f"{stat('total_highlight_noise_corrected')} |")
    return "\n".join(lines) + "\n"


def cases_markdown(rows) -> str:
    """The noise-corrected object-pixel total (in %) across every scene and map: a row per basis and setting, a
    column per case, and a last row with each case's reference noise (the original map's render, object pixels)."""
    cs = _cases(rows)
    by = {(r["scene"], r["map"], r["basis"], r["value"]): r for r in rows}
    lines = ["| basis | setting | " + " | ".join(f"{sc} / {mp}" for sc, mp in cs) + " |",
             "|---|---|" + "---|" * len(cs)]
    for b, v in dict.fromkeys((r["basis"], r["value"]) for r in rows):
        totals = (_f(by.get((sc, mp, b, v), {}), "total_object_noise_corrected") for sc, mp in cs)
        lines.append(f"| {b} | {v} | " + " | ".join(map(_pct, totals)) + " |")
    noise = [next(_f(r, "noise_original") for r in rows if (r["scene"], r["map"]) == c) for c in cs]
    lines.append("| *reference noise* | | " + " | ".join(_pct(x) for x in noise) + " |")
    return "\n".join(lines) + "\n"


def _slug(x: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in x)


def plots(out: Path, rows, timings) -> list:
    """``error_<scene>_<map>.png`` per case (module docstring); returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tm = {tuple(t[k] for k in KEY_COLUMNS): t for t in timings}
    names = list(dict.fromkeys(r["basis"] for r in rows))
    paths = []
    for sc, mp in _cases(rows):
        fig, axes = plt.subplots(1, 3, figsize=(14, 4.4))
        for bi, b in enumerate(names):
            rs = [r for r in rows if (r["scene"], r["map"], r["basis"]) == (sc, mp, b)]
            if not rs:
                continue
            for ax, xkey in zip(axes, ("terms", "transfer_floats", "relight_s")):
                pts = sorted((_f(tm.get(tuple(r[k] for k in KEY_COLUMNS), {}), xkey) if xkey == "relight_s"
                              else _f(r, xkey), _f(r, "total_object"), _f(r, "lighting_object")) for r in rs)
                x = np.array([p[0] for p in pts])
                ax.plot(x, 100 * np.array([p[1] for p in pts]), "o-", color=f"C{bi}", label=b)
                ax.plot(x, 100 * np.array([p[2] for p in pts]), "x--", color=f"C{bi}", alpha=0.6)
        noise = np.nanmedian([_f(r, "noise_original") for r in rows if (r["scene"], r["map"]) == (sc, mp)])
        for ax, xl in zip(axes, ("lighting terms kept", "transfer floats per vertex and component",
                                 "relighting time (s, rough)")):
            ax.axhline(100 * noise, color="0.5", ls=":", lw=1, label="reference noise")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel(xl)
            ax.set_ylabel("object-pixel relRMSE (%)")
            ax.grid(alpha=0.3, which="both")
        axes[0].legend(fontsize=8)
        fig.suptitle(f"{sc} / {mp}: PRT vs Mitsuba direct under the original map (solid: total, dashed: the "
                     "lighting alone, dotted: the reference's own noise)")
        fig.tight_layout()
        p = out / f"error_{_slug(sc)}_{_slug(mp)}.png"
        _savefig(fig, p)
        plt.close(fig)
        paths.append(p)
    return paths


def write_outputs(out: Path, rows, timings, study=None) -> None:
    if not rows:
        return
    out = Path(out)
    _write_csv(out / "results.csv", rows, COLUMNS)
    _write_csv(out / "timings.csv", timings, TIMING_COLUMNS)
    title = study.name if study is not None else "bases study"
    atomic_write(out / "results.md", f"# ibrush: {title}\n\n" + summary_markdown(rows) + "\n"
                 + "### The total per case\n\nNoise-corrected object-pixel relRMSE in % (PRT vs Mitsuba under the "
                   "original map).\n\n" + cases_markdown(rows) + "\n" + markdown(rows, timings, study))
    plots(out, rows, timings)


def small_study(scene=None, lighting=None) -> BasesStudy:
    """The study of ``ibrush study bases`` (:data:`SMALL`), on ``scene`` and ``lighting`` when given (a scene or
    mesh file / validation scene name, an env map file or ``"sunsky"``)."""
    d = {"study": {"kind": "bases", "name": "small bases study", "scenes": [scene] if scene else SMALL["scenes"],
                   "maps": [lighting] if lighting else SMALL["maps"], "spp": SMALL["spp"],
                   "resolution": SMALL["resolution"], "visibility_resolution": SMALL["visibility_resolution"]},
         "bases": SMALL["bases"]}
    return parse_bases_study(d, file="ibrush study bases", base=Path.cwd())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m validation.bases", description=__doc__.split("\n\n")[0])
    add_run_arguments(ap, study_help="study file (TOML); default: validation/studies/bases.toml", out="results/bases")
    args = ap.parse_args(argv)
    try:
        study = load_bases_study(args.study or BUILTIN)
    except IbrushError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    rows, stats = run_study(study, Path(args.out), store=args.store, scheduler=args.scheduler, n_workers=args.workers)
    print(summary_line(stats, len(rows), "basescells"))
    print(f"wrote {args.out}/results.csv, results.md, timings.csv, error_*.png ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
