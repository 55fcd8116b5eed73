"""Loaded scenes for the web app: the scene, its transfer engine, the mesh payload sent to the
browser once, and the "simplified model" used for vertices the current view does not cover.

Loading runs in a worker thread and reports progress (phase, fraction) that the server
forwards to the page's progress bar. A scene is loaded once per process and shared by all the
sessions that use it (the engine is read-only after construction).
"""
from __future__ import annotations

import struct
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from ..core.errors import IbrushError
from ..engine.pipeline import engine_for
from ..engine.visibility import compute_visibility
from ..geometry.scene import load_scene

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

    def public(self) -> dict:
        return {"phase": self.phase, "fraction": round(float(self.fraction), 4), "message": self.message,
                "done": self.done, "error": self.error, "elapsed": round(time.time() - self.started, 2)}


class LoadedScene:
    """A scene ready for interaction (see module docstring)."""

    def __init__(self, entry, scene, engine):
        self.entry = entry
        self.scene = scene
        self.engine = engine
        self.mesh_payload = mesh_payload(scene) + material_payload(engine.tables)
        # diffuse RGB level (BRDF value, cosine excluded) per vertex: the simplified model for
        # vertices that face away from the current view (median of each part's BRDF table, i.e.
        # the table without its specular peak; exact for Lambertian parts)
        levels = np.stack([np.median(t.data.reshape(-1, 3), 0) for t in engine.tables]).astype(np.float32)
        self.diffuse_rgb = levels[scene.vertex_part]

    def info(self) -> dict:
        s = self.scene
        return {"id": self.entry.id, "name": s.name, "vertices": s.n_vertices, "faces": int(len(s.faces)),
                "parts": [{"name": p.name, "material": p.bsdf.get("type"), "vertices": p.vertex_count}
                          for p in s.parts],
                "camera": s.camera.to_dict(), "mesh_hash": s.mesh_hash,
                "bbox": [s.vertices.min(0).tolist(), s.vertices.max(0).tolist()],
                "default_lighting": s.default_lighting,
                "precompute_seconds": round(float(self.engine.precompute_seconds), 2),
                "visibility_from_cache": bool(self.engine.visibility.from_cache)}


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


class SceneLoader:
    """Loads catalog entries in worker threads, one load per entry, with progress."""

    def __init__(self):
        self._lock = threading.Lock()
        self._loaded: dict[str, LoadedScene] = {}
        self._progress: dict[str, Progress] = {}
        self._threads: dict[str, threading.Thread] = {}

    def get(self, scene_id) -> LoadedScene | None:
        return self._loaded.get(scene_id)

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
            scene = load_scene(entry.spec)
            res = int(scene.settings.get("visibility_resolution", 32))
            # the content store verifies the cached bits as it reads them (no second read to ask first);
            # the message changes when rays are cast
            p.phase, p.fraction, p.message = "visibility", 0.05, f"visibility of {scene.n_vertices} vertices"

            def cb(done, total):
                p.message = f"visibility: {scene.n_vertices} vertices x {6 * res * res} directions"
                p.fraction = 0.05 + 0.65 * done / max(total, 1)

            compute_visibility(scene, res, progress=False, callback=cb)
            p.phase, p.fraction, p.message = "transfer", 0.72, "BRDF tables and transfer kernels"
            engine = engine_for(scene, progress=False)
            p.phase, p.fraction, p.message = "ready", 0.95, "first view"
            loaded = LoadedScene(entry, scene, engine)
            with self._lock:
                self._loaded[entry.id] = loaded
            p.fraction, p.done, p.message = 1.0, True, "ready"
        except IbrushError as exc:
            p.error = str(exc)
        except Exception as exc:  # a bug or a broken file: report, do not kill the server
            p.error = f"could not load the scene ({type(exc).__name__}: {exc})"
