"""Loaded scenes for the web app: the scene, its transfer engine, the mesh payload sent to the
browser once, and the "simplified model" used for vertices the current view does not cover.

Loading runs in a worker thread and reports progress (phase, fraction) that the server
forwards to the page's progress bar. A scene is loaded once per process and shared by all the
sessions that use it (the engine is read-only after construction).

What the page can show comes in three steps (issue 26, "show something at once, then refine"):

1. *preview*: as soon as the scene is read, its mesh payload and the unshadowed diffuse radiance of
   its default lighting (:func:`ibrush.engine.preview.unshadowed_radiance`) -- :meth:`SceneLoader.preview`;
2. *coarse*: when the scene's visibility is not in the content store, an engine on
   :func:`~ibrush.engine.visibility.coarse_visibility` (one ray per 4 x 4 texels: PRT with
   shadows, about 1 % from the full result on the 32k scan) is published as the loaded scene
   (``LoadedScene.refining``), so sessions attach and paint;
3. *full*: the full cast runs on (the progress bar says so), then the engine on it replaces the coarse
   one (:meth:`SceneLoader.get` returns the new one; the app moves each attached session over,
   :meth:`ibrush.web.state.WebSession.refine`).

A scene whose visibility is cached goes from 1 to 3 directly.
"""
from __future__ import annotations

import struct
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from ..core.backend import start_in_background as start_mitsuba
from ..core.errors import IbrushError
from ..core.threads import in_background
from ..engine.pipeline import engine_for
from ..engine.preview import unshadowed_radiance
from ..engine.visibility import coarse_visibility, compute_visibility
from ..geometry.camera import to_request as camera_to_request
from ..geometry.raycast import scene_for
from ..geometry.scene import load_scene
from ..lighting.model import preset

MESH_MAGIC = b"IBM1"
#: the page shades the shadow-mapped suns at each pixel with at most this many tabulated (non-Lambertian)
#: BRDFs, one 3-D texture slab each; a part past them keeps the per-vertex sun (docs/web-app.md)
PAGE_MAX_TABLES = 4


@dataclass
class Progress:
    phase: str = "queued"
    fraction: float = 0.0
    message: str = ""
    done: bool = False
    error: str | None = None
    started: float = field(default_factory=time.time)
    #: the mesh hash once the preview (mesh + unshadowed radiance) can be fetched, and the scene's camera
    #: (the page's form) for it
    mesh_hash: str | None = None
    camera: dict | None = None
    #: the loaded scene runs on coarse visibility while the full cast runs (``done`` is already set)
    refining: bool = False
    #: ``time.perf_counter()`` when each step was reached: "preview", "coarse" (if any), "ready"
    stamps: dict = field(default_factory=dict)

    def public(self) -> dict:
        return {"phase": self.phase, "fraction": round(float(self.fraction), 4), "message": self.message,
                "done": self.done, "error": self.error, "elapsed": round(time.time() - self.started, 2),
                "mesh_hash": self.mesh_hash, "camera": self.camera, "refining": self.refining}


@dataclass
class Preview:
    """What the page draws before the engine exists: the mesh payload (no BRDFs yet) and the unshadowed radiance
    ``(n, 3)`` float32 under ``lighting`` (the scene's default preset)."""

    scene: object
    mesh_payload: bytes
    lighting: object
    radiance: np.ndarray


class LoadedScene:
    """A scene ready for interaction (see module docstring)."""

    def __init__(self, entry, scene, engine, payload: bytes | None = None):
        self.entry = entry
        self.scene = scene
        self.engine = engine
        #: the engine stands on coarse visibility; the full one replaces this scene when cast
        self.refining = engine.visibility.factor > 1
        #: the mesh (the preview's, when it was published first) and the parts' BRDFs after it
        self.mesh_payload = (mesh_payload(scene) if payload is None else payload) + material_payload(engine.tables)
        # diffuse RGB level (BRDF value, cosine excluded) per vertex: the simplified model for
        # vertices that face away from the current view (median of each part's BRDF table, i.e.
        # the table without its specular peak; exact for Lambertian parts)
        levels = np.stack([np.median(t.data.reshape(-1, 3), 0) for t in engine.tables]).astype(np.float32)
        self.diffuse_rgb = levels[scene.vertex_part]
        self._picking_warmed = False

    def warm_picking(self) -> None:
        """Build the ray-casting scene that painting picks with (:func:`~ibrush.geometry.raycast.scene_for`, ~0.1 s
        for the 32k scan) and import scipy.spatial (the stroke's KD-tree) in the background, once: the session's
        first frame calls it when it has been sent, so neither delays that frame nor the first stroke (a warm
        start's scene read used to do both: its camera check built the ray-casting scene, and its part transform
        imported scipy.spatial; the check's verdict now comes from the content store, and no rotation needs no
        scipy)."""
        if not self._picking_warmed:
            self._picking_warmed = True
            in_background(_warm_picking, self.scene)

    def info(self) -> dict:
        s = self.scene
        return {"id": self.entry.id, "name": s.name, "vertices": s.n_vertices, "faces": int(len(s.faces)),
                "parts": [{"name": p.name, "material": p.bsdf.get("type"), "vertices": p.vertex_count}
                          for p in s.parts],
                "camera": s.camera.to_dict(), "mesh_hash": s.mesh_hash,
                "bbox": [s.vertices.min(0).tolist(), s.vertices.max(0).tolist()],
                "default_lighting": s.default_lighting,
                "precompute_seconds": round(float(self.engine.precompute_seconds), 2),
                "visibility_from_cache": bool(self.engine.visibility.from_cache), "refining": self.refining}


def mesh_payload(scene) -> bytes:
    """Binary mesh for the browser: ``b"IBM1"``, uint32 n_vertices, uint32 n_faces, then
    positions ``(n, 3)`` float32, normals ``(n, 3)`` float32, faces ``(m, 3)`` uint32 and
    vertex part ids ``(n,)`` uint32 (little endian)."""
    V = np.ascontiguousarray(scene.vertices, "<f4")
    N = np.ascontiguousarray(scene.normals, "<f4")
    F = np.ascontiguousarray(scene.faces, "<u4")
    P = np.ascontiguousarray(scene.vertex_part, "<u4")
    return MESH_MAGIC + struct.pack("<II", len(V), len(F)) + V.tobytes() + N.tobytes() + F.tobytes() + P.tobytes()


def material_payload(tables) -> bytes:
    """What the page needs to shade a sun at each pixel (docs/web-app.md "Wire formats"), after the
    mesh: uint32 n_parts, n_tables, then the tables' shape (n_theta_h, n_theta_d, n_phi_d: 0 without a
    table); per part 4 float32: its Lambertian BRDF RGB (1/sr, cosine excluded; 0 for a table part) and
    its slot (-1: Lambertian, k >= 0: table k, -2: neither, the page keeps its per-vertex sun), then 1
    uint32 per part: the table's samples cell-centred (1) or grid-aligned (0, MERL); then each table as
    ``(n_theta_h, n_theta_d, n_phi_d, 3)`` float16 (the engine's own :class:`~ibrush.materials.brdftable.BRDFTable`,
    Rusinkiewicz coordinates, padded to 4 bytes). ``tables``: the engine's per-part tables."""
    rows, slabs, centred = [], [], []
    for t in tables:
        data = np.asarray(t.data)
        if t.lambertian:
            rows.append([*data.reshape(-1, data.shape[-1])[0, :3], -1.0])
        elif len(slabs) < PAGE_MAX_TABLES and (not slabs or data.shape == slabs[0].shape):
            rows.append([0.0, 0.0, 0.0, float(len(slabs))])
            slabs.append(data[..., :3])
        else:
            rows.append([0.0, 0.0, 0.0, -2.0])
        centred.append(1 if t.cell_centred else 0)
    shape = slabs[0].shape[:3] if slabs else (0, 0, 0)
    out = struct.pack("<5I", len(tables), len(slabs), *shape)
    out += np.asarray(rows, "<f4").tobytes() + np.asarray(centred, "<u4").tobytes()
    for d in slabs:
        b = np.ascontiguousarray(np.minimum(d, 6e4), "<f2").tobytes()
        out += b + b"\0" * ((-len(b)) % 4)
    return out


class _Job:
    """``fn()`` run in a daemon thread; :meth:`result` waits for it and returns its value or raises its error."""

    def __init__(self, fn):
        self._value, self._error = None, None

        def run():
            try:
                self._value = fn()
            except BaseException as exc:  # noqa: BLE001 - re-raised in the waiting thread
                self._error = exc

        self._thread = threading.Thread(target=run, daemon=True, name=f"job {getattr(fn, '__name__', '')}")
        self._thread.start()

    def result(self):
        self._thread.join()
        if self._error is not None:
            raise self._error
        return self._value


def _warm_picking(scene) -> None:
    scene_for(scene)
    import scipy.spatial  # noqa: F401  (deferred: ~0.15 s; strokes.surface's KD-tree, ready before the first stroke)


class SceneLoader:
    """Loads catalog entries in worker threads, one load per entry, with progress."""

    def __init__(self):
        self._lock = threading.Lock()
        self._loaded: dict[str, LoadedScene] = {}
        self._progress: dict[str, Progress] = {}
        self._threads: dict[str, threading.Thread] = {}
        self._previews: dict[str, Preview] = {}

    def get(self, scene_id) -> LoadedScene | None:
        """The scene as loaded so far (coarse while ``refining``), or ``None``."""
        return self._loaded.get(scene_id)

    def preview(self, scene_id) -> Preview | None:
        """The scene's :class:`Preview` once its mesh is read (module docstring, step 1)."""
        return self._previews.get(scene_id)

    def progress(self, scene_id) -> Progress | None:
        return self._progress.get(scene_id)

    def start(self, entry) -> Progress:
        """Start loading ``entry`` unless it is loaded or loading; returns its progress."""
        with self._lock:
            if entry.id in self._loaded:
                return self._progress[entry.id]
            p = self._progress.get(entry.id)
            if p is not None and not p.error and not p.done:
                return p
            p = Progress()
            self._progress[entry.id] = p
            t = threading.Thread(target=self._load, args=(entry, p), daemon=True, name=f"load {entry.id}")
            self._threads[entry.id] = t
            t.start()
            return p

    def load_now(self, entry) -> LoadedScene:
        """Blocking load (used by tests and the command line)."""
        p = self.start(entry)
        t = self._threads.get(entry.id)
        if t is not None:
            t.join()
        if p.error:
            raise IbrushError(p.error)
        return self._loaded[entry.id]

    def _load(self, entry, p: Progress) -> None:
        try:
            p.phase, p.fraction, p.message = "mesh", 0.02, f"reading {entry.name}"
            start_mitsuba()  # while the stored arrays are read (a warm start needs Mitsuba first for the frame)
            scene = load_scene(entry.spec)
            L = preset(scene.default_lighting, int(scene.settings.get("l_srbfs", 162)))
            payload = mesh_payload(scene)

            def preview():  # numpy (the GIL released): alongside the visibility's read and the engine's set-up
                pv = Preview(scene, payload, L, unshadowed_radiance(scene, L))
                self._previews[entry.id] = pv
                p.camera = camera_to_request(scene.camera)
                p.mesh_hash, p.stamps["preview"] = scene.mesh_hash, time.perf_counter()
                return pv

            pv = _Job(preview)
            res = int(scene.settings.get("visibility_resolution", 32))
            # the content store verifies the cached bits as it reads them (no second read to ask first)
            p.phase, p.fraction, p.message = "visibility", 0.05, f"visibility of {scene.n_vertices} vertices"
            vis = compute_visibility(scene, res, progress=False, cached_only=True)
            if vis is None:  # shown on coarse visibility first, then the full cast
                p.message = f"visibility: one ray per 16 directions, {scene.n_vertices} vertices"
                self._publish(entry, scene, pv, coarse_visibility(scene, res), p, "transfer", 0.1)
                p.refining, p.done, p.stamps["coarse"] = True, True, time.perf_counter()

                def cb(done, total):
                    p.phase = "refining"
                    p.message = (f"full visibility: {scene.n_vertices} vertices x {6 * res * res} directions "
                                 "(the view shows one ray per 16)")
                    p.fraction = 0.15 + 0.8 * done / max(total, 1)

                vis = compute_visibility(scene, res, progress=False, callback=cb)
            self._publish(entry, scene, pv, vis, p, "transfer", 0.95)
            p.fraction, p.done, p.refining, p.message = 1.0, True, False, "ready"
            p.stamps["ready"] = time.perf_counter()
        except IbrushError as exc:
            p.error = str(exc)
        except Exception as exc:  # a bug or a broken file: report, do not kill the server
            p.error = f"could not load the scene ({type(exc).__name__}: {exc})"

    def _publish(self, entry, scene, pv: "_Job", vis, p: Progress, phase: str, fraction: float) -> None:
        """Build the engine on ``vis`` and make it the loaded scene (the progress says so first); ``pv``: the job
        making the :class:`Preview`, which is published before the loaded scene."""
        if not p.done:
            p.phase, p.fraction, p.message = phase, fraction, "BRDF tables and transfer kernels"
        engine = engine_for(scene, progress=False, visibility=vis)
        loaded = LoadedScene(entry, scene, engine, pv.result().mesh_payload)
        with self._lock:
            self._loaded[entry.id] = loaded
