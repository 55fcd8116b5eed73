"""One design session of the web app (one per browser tab): the undoable document, the
history, the current view, the radiance it streams, and autosave to its session folder.

The **document** is what undo and redo move through: the lighting, the strokes, the tone map
and the background photograph. Every action builds a new document from a copy of the current
one and only then replaces it, so an action that raises leaves the session as it was. Actions
that belong to one mouse gesture (painting a stroke, dragging a stroke, rotating the lighting)
carry the same ``gesture`` id and form one history entry.

Each change is written atomically to ``<session folder>/session.json`` (``format
ibrush-web-session``, ``version 1``) before the request returns, so a killed server or a closed
tab loses nothing; :meth:`WebSession.load` restores a session from its folder.
"""
from __future__ import annotations

import json
import re
import secrets
import struct
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..camera import from_request as camera_from_request  # noqa: F401  (re-exported)
from ..camera import to_request as camera_to_request
from ..errors import IbrushError
from ..lighting import Lighting
from ..tonemap import ToneMap
from . import brushes
from .envedit import EnvRef, EnvStore

FORMAT = "ibrush-web-session"
VERSION = 1
MAX_HISTORY = 200
SESSION_ID = re.compile(r"^[A-Za-z0-9_-]{8,64}$")
FRAME_MAGIC = b"IBR1"
PREVIEW_HEIGHT = 64
DTYPES = {"f32": (1, np.dtype("<f4")), "f16": (2, np.dtype("<f2"))}


def new_session_id() -> str:
    return secrets.token_urlsafe(12)


def check_session_id(sid) -> str:
    if not isinstance(sid, str) or not SESSION_ID.match(sid):
        raise IbrushError("malformed session id", field="session")
    return sid


@dataclass
class Document:
    """The undoable state of a session."""

    lighting: Lighting
    tonemap: ToneMap = field(default_factory=ToneMap)
    strokes: list = field(default_factory=list)
    background: str | None = None  # file name inside the session folder
    next_stroke_id: int = 1
    #: the lighting the strokes are solved on top of (preset, loaded env map, rotations)
    base_lighting: Lighting | None = None
    #: the imported env map and its group scales (envedit.EnvRef), when one is active
    env: object = None

    def copy(self) -> "Document":
        return Document(self.lighting.copy(), self.tonemap, [brushes.copy_stroke(s) for s in self.strokes],
                        self.background, self.next_stroke_id,
                        None if self.base_lighting is None else self.base_lighting.copy(), self.env)

    def to_dict(self) -> dict:
        return {"lighting": self.lighting.to_dict(), "tonemap": self.tonemap.to_dict(),
                "strokes": [brushes.stroke_to_dict(s) for s in self.strokes], "background": self.background,
                "next_stroke_id": self.next_stroke_id,
                "base_lighting": None if self.base_lighting is None else self.base_lighting.to_dict(),
                "env": None if self.env is None else self.env.to_dict()}

    @classmethod
    def from_dict(cls, d: dict, scene=None) -> "Document":
        base = d.get("base_lighting")
        bg = d.get("background")
        if bg is not None and (not isinstance(bg, str) or not re.fullmatch(r"background-[0-9a-f]{12}\.png", bg)):
            raise IbrushError("bad background file name", field="background")
        return cls(Lighting.from_dict(d["lighting"]), ToneMap.from_dict(d.get("tonemap", {})),
                   [brushes.stroke_from_dict(s, scene) for s in d.get("strokes", [])], bg,
                   int(d.get("next_stroke_id", 1)), None if base is None else Lighting.from_dict(base),
                   None if d.get("env") is None else EnvRef.from_dict(d["env"]))


class Display:
    """What the session shows: T' of the current view for front-facing vertices (the solver's
    cached view, extra lobes as extra columns) plus the diffuse simplified model for the vertices
    facing away (so orbiting shows no black holes), and the session's :class:`brushes.Painter`."""

    def __init__(self, loaded):
        self.loaded = loaded
        self.painter = brushes.Painter(loaded) if brushes.available() else None
        self._fill: dict = {}
        self._last_fill = None
        self.last_view_seconds = 0.0

    def view_transfer(self, eye, L):
        t0 = time.perf_counter()
        if self.painter is not None:
            vt = self.painter.view_transfer(eye, L)
        else:
            vt = self.loaded.engine.view(np.asarray(eye, float), L.centres, L.bandwidths)
        self.last_view_seconds = time.perf_counter() - t0
        return vt

    def _fill_matrix(self, L, stale_ok: bool = False):
        """``V cos dOmega @ K`` for every vertex, ``(n_vertices, n_l)`` float32: the diffuse
        transfer, independent of the view. The base grid's block is cached per grid, each added
        lobe's column per lobe. With ``stale_ok`` (the steps of a rotation drag, when only the
        camera's back-facing vertices use it) a missing base block returns ``None``."""
        eng = self.loaded.engine
        nb = L.n_base if 0 < L.n_base <= L.n else L.n
        bkey = ("base", L.centres[:nb].tobytes(), L.bandwidths[:nb].tobytes())
        if bkey not in self._fill:
            if stale_ok:
                return None
            for k in [k for k in self._fill if k[0] == "base"][2:]:
                del self._fill[k]
            self._fill[bkey] = eng.weights @ eng.kernel(L.centres[:nb], L.bandwidths[:nb])
        cols = [self._fill[bkey]]
        for j in range(nb, L.n):
            lk = ("lobe", L.centres[j].tobytes(), float(L.bandwidths[j]))
            if lk not in self._fill:
                if len(self._fill) > 64:
                    for k in [k for k in self._fill if k[0] == "lobe"][:16]:
                        del self._fill[k]
                kv = (eng.G_T @ (eng.P @ eng.A(L.centres[j:j + 1], L.bandwidths[j:j + 1]))).astype(np.float32)
                self._fill[lk] = eng.weights @ kv
            cols.append(self._fill[lk])
        return cols

    def radiance(self, eye, L, stale_ok: bool = False) -> np.ndarray:
        vt = self.view_transfer(eye, L)
        I = vt.radiance(L.coeffs)
        back = ~vt.front
        if back.any():
            cols = self._fill_matrix(L, stale_ok)
            if cols is None and self._last_fill is not None and len(self._last_fill) == len(I):
                fill = self._last_fill  # the previous lighting's, for vertices the camera cannot see
            else:
                cols = cols if cols is not None else self._fill_matrix(L)
                c = np.asarray(L.coeffs, np.float32)
                fill = cols[0] @ c[:cols[0].shape[1]]
                off = cols[0].shape[1]
                for col in cols[1:]:
                    fill += col.reshape(-1, 1) * c[off][None, :]
                    off += 1
                fill = self.loaded.diffuse_rgb * fill
            self._last_fill = fill
            I[back] = fill[back]
        return I


class WebSession:
    """See the module docstring. Not thread-safe by itself: the server serialises the calls of
    one session (an asyncio lock per session) and runs them in a worker thread."""

    def __init__(self, sid: str, folder: Path, scene_id: str, doc: Document | None = None, camera: dict | None = None):
        self.id = check_session_id(sid)
        self.folder = Path(folder)
        self.scene_id = scene_id
        self.mesh_hash: str | None = None
        self.doc = doc
        self.camera = camera  # page camera dict (see camera_from_request)
        self.undo_stack: list[tuple[str, Document]] = []
        self.redo_stack: list[tuple[str, Document]] = []
        self.last_gesture: str | None = None
        self.created = time.time()
        self.updated = time.time()
        self.loaded = None  # runtime.LoadedScene once ready
        self.attached = False  # set last by attach(): the session is complete
        self.display: Display | None = None
        self.solution = None  # the last ibrush.solve.Solution
        self.stroke_counter = 0
        self.drag = None  # (gesture, RotationDrag) of the rotation tool
        self.rotating = False  # a rotation drag is in progress (see Display.radiance)
        self.seq = 0
        self.warnings: list[str] = []
        self._save_lock = threading.Lock()
        self.last_solve: dict = {}
        self.radiance_cache: tuple | None = None
        self.envs = EnvStore(self.folder)

    # ------------------------------------------------------------------ scene
    def attach(self, loaded) -> None:
        """Bind the loaded scene; create the initial document or check the restored one."""
        from ..lighting import preset

        self.loaded = loaded
        self.display = Display(loaded)
        sc = loaded.scene
        if self.doc is None:
            L = preset(sc.default_lighting, int(sc.settings.get("l_srbfs", 162)))
            self.doc = Document(L, ToneMap(), base_lighting=L.copy())
            self.mesh_hash = sc.mesh_hash
        elif self.mesh_hash and self.mesh_hash != sc.mesh_hash:
            self.warnings.append("the scene's mesh changed since this session was saved; strokes may not fit it")
            self.mesh_hash = sc.mesh_hash
        else:
            self.mesh_hash = sc.mesh_hash
        if self.camera is None:
            self.camera = camera_to_request(sc.camera)
        if self.doc.strokes and self.display.painter is not None:
            try:  # residuals of the restored strokes (the lighting itself was saved)
                _, self.solution = self.display.painter.solve(self.doc)
            except IbrushError as exc:
                self.warnings.append(str(exc))
        self.save()
        self.attached = True

    def solve(self, doc: "Document") -> "Document":
        """Re-solve ``doc``'s lighting from its strokes (in place; returns it). With an imported
        map grouped by a mask, the strokes solve the group scales (:func:`envimport.solve_groups`)."""
        if doc.env is not None:
            env, meta = self.envs.get(doc.env)
            if meta.get("masked"):
                from ..envimport import solve_groups

                sol = solve_groups(self.loaded.scene, replace(env, scales=np.ones_like(env.scales)), doc.strokes,
                                   engine=self.loaded.engine)
                doc.env = EnvRef.make(doc.env.key, sol.scales)
                doc.lighting = replace(env, scales=sol.scales).lighting()
                doc.lighting.name = meta.get("name") or "imported"
                self.solution = None
                self.last_solve = {"seconds": round(float(sol.seconds), 5), "groups": int(env.n_groups),
                                   "painted": int(sum(s.n_vertices for s in doc.strokes if s.enabled))}
                return doc
        if self.display.painter is None:
            raise IbrushError("this ibrush has no stroke solver (ibrush.solve)")
        L, sol = self.display.painter.solve(doc)
        doc.lighting = L
        self.solution = sol
        if sol is not None:
            self.last_solve = {"seconds": round(float(sol.seconds), 5), "painted": int(sol.n_painted),
                               "lights": int(sol.n_lights)}
        return doc

    def results(self) -> dict:
        """Per-stroke results under the current lighting (cached per document state)."""
        if self.doc is None or self.display is None or self.display.painter is None or not self.doc.strokes:
            return {}
        L = self.doc.lighting
        key = (tuple(id(s) for s in self.doc.strokes), L.centres.tobytes(), L.coeffs.tobytes())
        if getattr(self, "_results", (None,))[0] != key:
            self._results = (key, brushes.stroke_results(self.display.painter, self.doc.strokes, L))
        return self._results[1]

    @property
    def ready(self) -> bool:
        return self.attached and self.loaded is not None and self.doc is not None

    def require_ready(self):
        if not self.ready:
            raise IbrushError("the scene is still loading; wait for the progress bar to finish", field="scene")

    # ------------------------------------------------------------------ view and radiance
    def eye(self) -> np.ndarray:
        return np.asarray(self.camera["origin"], float)

    def ensure_view(self):
        self.require_ready()
        return self.display.view_transfer(self.eye(), self.doc.lighting)

    def radiance(self) -> np.ndarray:
        self.require_ready()
        L = self.doc.lighting
        key = (self.eye().tobytes(), L.centres.tobytes(), L.bandwidths.tobytes(), L.coeffs.tobytes())
        if self.radiance_cache is not None and self.radiance_cache[0] == key:
            return self.radiance_cache[1]
        I = self.display.radiance(self.eye(), L, stale_ok=self.last_gesture is not None and self.rotating)
        self.radiance_cache = (key, I)
        return I

    def frame(self, dtype: str = "f32", tag: int = 0, fresh: bool = False) -> bytes:
        """The binary radiance frame (see docs/web-app.md "Wire formats")."""
        code, dt = DTYPES[dtype]
        I = self.radiance()
        L = self.doc.lighting
        prev = preview_latlong(L)
        self.seq += 1
        flags = 1 if fresh else 0
        n = len(I)
        head = FRAME_MAGIC + struct.pack("<11I", self.seq, n, code, L.n, prev.shape[0], prev.shape[1], flags,
                                         int(tag) & 0xFFFFFFFF, L.n_base, 0, 0)
        rad = np.ascontiguousarray(np.nan_to_num(I, nan=0.0, posinf=6e4 if code == 2 else 3e38), dt).tobytes()
        rad += b"\0" * ((-len(rad)) % 4)
        lobes = np.concatenate([L.centres, L.bandwidths[:, None], L.coeffs], 1).astype("<f4").tobytes()
        pv = np.ascontiguousarray(np.minimum(prev, 6e4), "<f2").tobytes()
        return head + rad + lobes + pv

    # ------------------------------------------------------------------ actions and history
    def apply(self, label: str, fn, gesture: str | None = None) -> None:
        """Run ``fn(doc_copy) -> Document | None`` and make the result current (one history entry
        per label+gesture). Any exception leaves the session unchanged."""
        self.require_ready()
        new = self.doc.copy()
        out = fn(new)
        new = out if out is not None else new
        if new.env is not None:  # an edit that moved the lobes (rotation) leaves the imported map
            env, meta = self.envs.get(new.env)
            nb = env.base.n
            if new.lighting.n < nb or new.lighting.centres[:nb].tobytes() != env.base.centres.tobytes():
                if meta.get("masked"):
                    raise IbrushError("the lighting cannot be rotated while an imported map is edited by mask "
                                      "groups (undo the mask or start from a preset first)", field="env")
                new.env = None
        new_entry = gesture is None or gesture != self.last_gesture
        if new_entry:
            self.undo_stack.append((label, self.doc))
            del self.undo_stack[:-MAX_HISTORY]
        self.redo_stack.clear()
        self.last_gesture = gesture
        self.doc = new
        self.save(history=new_entry)

    def gesture_base(self, gesture: str | None) -> Document:
        """The document as it was when ``gesture`` started (the current one for a new gesture)."""
        if gesture is not None and gesture == self.last_gesture and self.undo_stack:
            return self.undo_stack[-1][1]
        return self.doc

    def undo(self) -> str:
        self.require_ready()
        if not self.undo_stack:
            raise IbrushError("nothing to undo")
        label, doc = self.undo_stack.pop()
        self.redo_stack.append((label, self.doc))
        self.doc = doc
        self.last_gesture = None
        self.save()
        return label

    def redo(self) -> str:
        self.require_ready()
        if not self.redo_stack:
            raise IbrushError("nothing to redo")
        label, doc = self.redo_stack.pop()
        self.undo_stack.append((label, self.doc))
        self.doc = doc
        self.last_gesture = None
        self.save()
        return label

    def set_camera(self, cam: dict, save: bool = True) -> None:
        camera_from_request(cam)  # validates
        self.camera = dict(cam)
        if save:
            self.save()

    # ------------------------------------------------------------------ state for the page
    def public(self, catalog=None, loader=None) -> dict:
        out = {"id": self.id, "scene_id": self.scene_id, "ready": self.ready, "camera": self.camera,
               "brushes": brushes.available(),
               "warnings": list(self.warnings), "created": self.created, "updated": self.updated}
        if catalog is not None:
            try:
                out["scene_name"] = catalog.get(self.scene_id).name
            except IbrushError:
                out["scene_name"] = self.scene_id
        if loader is not None and not self.ready:
            p = loader.progress(self.scene_id)
            out["progress"] = p.public() if p else None
        if self.loaded is not None:
            out["scene"] = self.loaded.info()
        if self.doc is not None and self.loaded is not None:
            d = self.doc
            res = self.results()
            out.update({
                "tonemap": d.tonemap.to_dict(),
                "lighting": {"n": d.lighting.n, "n_base": d.lighting.n_base, "name": d.lighting.name},
                "strokes": [brushes.stroke_public(s, d.tonemap, res.get(s.id), self.loaded.scene) for s in d.strokes],
                "background": d.background is not None,
                "undo": [label for label, _ in self.undo_stack[-1:]], "redo": [label for label, _ in self.redo_stack[-1:]],
                "can_undo": bool(self.undo_stack), "can_redo": bool(self.redo_stack),
                "last_solve": self.last_solve,
                "env": self.env_public(),
            })
        return out

    def env_public(self):
        if self.doc is None or self.doc.env is None:
            return None
        try:
            env, meta = self.envs.get(self.doc.env)
        except IbrushError as exc:
            return {"error": str(exc)}
        from .envedit import public

        return public(env, meta, self.doc.env)

    # ------------------------------------------------------------------ files
    @property
    def path(self) -> Path:
        return self.folder / "session.json"

    def save(self, history: bool = True) -> None:
        """Write ``session.json`` (the document, camera, ids) and, with ``history``,
        ``history.json`` (the undo and redo stacks), each atomically (temporary file, then
        ``os.replace``). Survives a killed server; ``history.json`` is fsynced, the frequent
        ``session.json`` writes during a drag are not (a kill loses nothing, only a power cut
        could lose the last fraction of a second)."""
        self.updated = time.time()
        d = {"format": FORMAT, "version": VERSION, "id": self.id, "scene_id": self.scene_id,
             "mesh_hash": self.mesh_hash, "camera": self.camera, "created": self.created, "updated": self.updated,
             "stroke_counter": self.stroke_counter,
             "document": None if self.doc is None else self.doc.to_dict()}
        with self._save_lock:
            self.folder.mkdir(parents=True, exist_ok=True)
            _write(self.path, json.dumps(d, separators=(",", ":")), durable=self.last_gesture is None)
            if history:
                h = {"format": FORMAT + "-history", "version": VERSION,
                     "undo": [[label, doc.to_dict()] for label, doc in self.undo_stack],
                     "redo": [[label, doc.to_dict()] for label, doc in self.redo_stack]}
                _write(self.folder / "history.json", json.dumps(h, separators=(",", ":")), durable=True)

    @classmethod
    def load(cls, folder: Path) -> "WebSession":
        folder = Path(folder)
        path = folder / "session.json"
        try:
            d = json.loads(path.read_text())
        except FileNotFoundError:
            raise IbrushError("no such session", field="session") from None
        except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise IbrushError(f"the session file is damaged ({exc})", file=path) from None
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise IbrushError(f"not an ibrush web session (expected format '{FORMAT}')", file=path, field="format")
        if d.get("version") != VERSION:
            raise IbrushError(f"unknown session version {d.get('version')!r}", file=path, field="version")
        s = cls(d["id"], folder, d["scene_id"], camera=d.get("camera"))
        s.mesh_hash = d.get("mesh_hash")
        s.stroke_counter = int(d.get("stroke_counter", 0))
        s.created = float(d.get("created", time.time()))
        s.updated = float(d.get("updated", s.created))
        hist = folder / "history.json"
        if hist.exists():
            try:
                h = json.loads(hist.read_text())
                d["undo"], d["redo"] = h.get("undo", []), h.get("redo", [])
            except (OSError, ValueError, AttributeError):
                s.warnings.append("the undo history could not be read; the document is intact")
        s._pending = d  # documents are parsed once the scene is loaded (strokes need the mesh)
        return s

    def restore_documents(self) -> None:
        """Parse the saved document and history (after the scene is loaded)."""
        d = getattr(self, "_pending", None)
        if d is None:
            return
        self._pending = None
        scene = self.loaded.scene if self.loaded is not None else None
        if d.get("document") is not None:
            try:
                self.doc = Document.from_dict(d["document"], scene)
            except (IbrushError, KeyError, TypeError, ValueError) as exc:
                self.doc = None
                keep = self.folder / f"session.unreadable-{int(time.time())}.json"
                try:  # never overwrite what could not be read
                    keep.write_text(json.dumps(d))
                except OSError:
                    pass
                self.warnings.append(f"the saved session could not be restored ({exc}); started afresh "
                                     f"(the old file is kept as {keep.name})")
                return
        try:
            self.undo_stack = [(str(label), Document.from_dict(doc, scene)) for label, doc in d.get("undo", [])]
            self.redo_stack = [(str(label), Document.from_dict(doc, scene)) for label, doc in d.get("redo", [])]
        except (IbrushError, KeyError, TypeError, ValueError) as exc:
            self.undo_stack, self.redo_stack = [], []
            self.warnings.append(f"the undo history could not be restored ({exc})")


def _write(path: Path, text: str, durable: bool) -> None:
    """Atomic write: a temporary file in the same folder, (fsync,) ``os.replace``."""
    import os
    import tempfile

    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            if durable:
                fh.flush()
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


_preview_basis: dict = {}


def preview_latlong(L: Lighting, height: int = PREVIEW_HEIGHT) -> np.ndarray:
    """The env map as a small Mitsuba-convention lat-long image ``(H, 2H, 3)`` float32: the same
    lobe sum as :meth:`Lighting.to_latlong`, with the SRBF matrix of the basis cached (a lighting
    change is then one small matrix product)."""
    from .. import sphere, srbf

    key = (L.centres.tobytes(), L.bandwidths.tobytes(), height)
    G = _preview_basis.get(key)
    if G is None:
        if len(_preview_basis) > 6:
            _preview_basis.pop(next(iter(_preview_basis)))
        d = sphere.latlong_pixel_directions(height, 2 * height).reshape(-1, 3)
        G = srbf.evaluate(d, L.centres, L.bandwidths).astype(np.float32)
        _preview_basis[key] = G
    img = G @ np.asarray(L.coeffs, np.float32)
    return np.maximum(img, 0.0).reshape(height, 2 * height, 3)
