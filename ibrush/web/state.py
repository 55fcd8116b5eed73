"""One design session of the web app (one per browser tab): a thin wrapper over
:class:`ibrush.session.model.Session`, which holds the strokes, lighting, base lighting, tone map and
history, solves, re-targets after rotations and saves. The wrapper adds what only the app has:

* the page's camera (three.js conventions, :func:`ibrush.geometry.camera.from_request`) and the per-tab
  bookkeeping (id, catalog scene id, stroke counter, times), saved in the session's ``app`` field;
* actions: :meth:`WebSession.apply` runs an edit on a :class:`Document` (a mutable draft of the
  session's working state: lighting, base lighting, tone map, strokes, background photograph,
  imported map) and commits it with the request's ``gesture`` id, so a whole mouse gesture is one
  history entry (:meth:`ibrush.session.model.Session.commit`); an edit that raises leaves the session as
  it was;
* the display (:class:`Display`: the solver's view transfer for front-facing vertices, a diffuse
  model for the others) and the binary radiance frame streamed over the WebSocket.

Each change is saved in ``<session folder>/session.json`` + ``session.<generation>.npz``
(format ``ibrush-session`` version 2, :meth:`ibrush.session.model.Session.save`, atomic) before the
request returns, so a killed server or a closed tab loses nothing and ``ibrush validate
--lighting FOLDER`` / ``ibrush solve FOLDER`` read the same session. Folders saved by the app
before (``ibrush-web-session`` version 1 with ``history.json``) open too and are written in the
new format from their first change.
"""
from __future__ import annotations

import contextlib
import json
import re
import secrets
import shutil
import struct
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..core.cache import atomic_write, bounded_cache
from ..core.errors import IbrushError, SaveError
from ..core.tonemap import ToneMap, luminance
from ..engine.sharp_radiance import for_engine, sharp_radiance
from ..geometry import sphere
from ..geometry.camera import from_request as camera_from_request  # noqa: F401  (re-exported)
from ..geometry.camera import to_request as camera_to_request
from ..lighting import srbf
from ..lighting.model import Lighting, preset
from ..lighting.shadow_parts import cosine_vectors, split
from ..session.model import FORMAT, READS, VERSION, WEB_FORMAT, Session
from ..solver.groups import solve_groups
from . import painting
from .envedit import EnvRef, EnvStore, public
from .models import MAX_PAINTED_VERTICES

#: undo entries the app keeps (the session's history holds one state more: the start)
MAX_HISTORY = 200
SESSION_ID = re.compile(r"^[A-Za-z0-9_-]{8,64}$")
FRAME_MAGIC = b"IBR1"
PREVIEW_HEIGHT = 64
DTYPES = {"f32": (1, np.dtype("<f4")), "f16": (2, np.dtype("<f2"))}
#: sharp lights at most this wide (angular radius, radians) are the page's shadow-mapped suns as they
#: are; a wider one is split into compact parts first (Display.shadow_suns), each at most
#: SHADOW_MAP_MAX_PART_RADIUS wide (equivalent radius, ibrush.lighting.shadow_parts)
SHADOW_MAP_MAX_RADIUS = float(np.deg2rad(2.0))
SHADOW_MAP_MAX_PART_RADIUS = float(np.deg2rad(5.0))
#: the page shadow-maps at most this many lights and parts, of them at most SHADOW_MAP_MAX_SUNS lights at
#: most SHADOW_MAP_MAX_RADIUS wide (the brightest), each at least this share of the brightest one's luminous
#: power (a dimmer one's shadow is not visible next to it). The viewer's depth atlas holds 16 (viewer.js
#: MAX_SUNS); 6 keeps a lighting change within 2x of the per-vertex draw in software GL (validation.page_shadows,
#: 2026-12-22, medians of 3 rounds: 6 lights 1.41-1.58x, 8 lights 2.07x, 16 lights 3.05-3.58x) and is what the
#: multi-scale solve's fine lobes split into on the statue (6 parts of 3-5 degrees)
SHADOW_MAP_MAX_LIGHTS = 6
#: a wide light is split into at most this many compact parts (the atlas's tiles), of which the brightest
#: that SHADOW_MAP_MAX_LIGHTS leaves room for are mapped (a split into at most 6 found 3 compact parts of the
#: multi-scale fine lobes, 3.6 % from Mitsuba; into at most 16, 6 parts carrying 91 % of the power, 2.7 %)
SHADOW_MAP_SPLIT_PARTS = 16
SHADOW_MAP_MAX_SUNS = 4
SHADOW_MAP_MIN_SHARE = 0.02


def new_session_id() -> str:
    return secrets.token_urlsafe(12)


def check_session_id(sid) -> str:
    if not isinstance(sid, str) or not SESSION_ID.match(sid):
        raise IbrushError("malformed session id", field="session")
    return sid


@dataclass
class Document:
    """A mutable draft of a session's working state for one action (see the module docstring).
    Lightings and strokes are shared with the session, never changed in place: an edit assigns
    new ones."""

    lighting: Lighting
    tonemap: ToneMap = field(default_factory=ToneMap)
    strokes: list = field(default_factory=list)
    background: str | None = None  # file name inside the session folder
    next_stroke_id: int = 1
    #: the lighting the strokes are solved on top of (preset, loaded env map, rotations)
    base_lighting: Lighting | None = None
    #: the imported env map and its group scales (envedit.EnvRef), when one is active
    env: object = None
    #: the solver of the strokes: "paper" or "multiscale" (ibrush.solver.registry)
    solver: str = "paper"
    #: the lighting was turned by a rotation, not solved (ibrush.session.state.State.held)
    held: bool = False

    @classmethod
    def of(cls, st) -> "Document":
        """The draft of a :class:`ibrush.session.model.State`."""
        x = dict(st.extra)
        bg = x.get("background")
        if bg is not None and (not isinstance(bg, str) or not re.fullmatch(r"background-[0-9a-f]{12}\.png", bg)):
            raise IbrushError("bad background file name", field="background")
        env = x.get("env")
        return cls(st.lighting, st.tonemap, list(st.strokes), bg, int(x.get("next_stroke_id", 1)), st.base,
                   None if env is None else EnvRef.from_dict(env), st.solver, st.held)

    def extra(self) -> dict:
        return {"background": self.background, "next_stroke_id": self.next_stroke_id,
                "env": None if self.env is None else self.env.to_dict()}


class Display:
    """What the session shows: T' of the current view for front-facing vertices (the solver's
    cached view, extra lobes as extra columns) plus the diffuse simplified model for the vertices
    facing away (so orbiting shows no black holes)."""

    def __init__(self, loaded, web: "WebSession"):
        self.loaded = loaded
        self.web = web
        #: the diffuse transfer's base-grid blocks (per grid) and added-lobe columns (per lobe)
        self._fill_base = bounded_cache(3)
        self._fill_lobes = bounded_cache(64)
        self._last_fill = None
        self.last_view_seconds = 0.0

    def view_transfer(self, eye, L):
        t0 = time.perf_counter()
        vt = self.web.session.view_transfer(np.asarray(eye, float), L)
        self.last_view_seconds = time.perf_counter() - t0
        return vt

    def _fill_matrix(self, L, stale_ok: bool = False):
        """``V cos dOmega @ K`` for every vertex, ``(n_vertices, n_l)`` float32: the diffuse
        transfer, independent of the view (``K``: :meth:`ibrush.engine.transfer.TransferEngine.kernel`,
        for the base grid and each added lobe alike). The base grid's block is cached per grid, each
        added lobe's column per lobe. With ``stale_ok`` (the steps of a rotation drag, when only the
        camera's back-facing vertices use it) a missing base block returns ``None``."""
        eng = self.loaded.engine
        nb = L.n_grid
        bkey = (L.centres[:nb].tobytes(), L.bandwidths[:nb].tobytes())
        if stale_ok and bkey not in self._fill_base:
            return None
        cols = [self._fill_base.get_or_make(
            bkey, lambda: eng.weights @ eng.kernel(L.centres[:nb], L.bandwidths[:nb]))]
        for j in range(nb, L.n):
            # the engine's one kernel (it knows its projection: G_T P A, or the lobe itself for "direct")
            cols.append(self._fill_lobes.get_or_make(
                (L.centres[j].tobytes(), float(L.bandwidths[j])),
                lambda j=j: eng.weights @ eng.kernel(L.centres[j:j + 1], L.bandwidths[j:j + 1])))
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
        if L.sharp:  # sun discs and lamp regions, sharp (ibrush.engine.sharp_radiance); coarse during a rotation drag

            I = I + sharp_radiance(self.loaded.engine, eye, L, "coarse" if stale_ok else "full")
        return I

    def shadow_suns(self, eye, L, stale_ok: bool = False) -> list:
        """The sharp lights (or parts of them) the page shadow-maps, at most :data:`SHADOW_MAP_MAX_LIGHTS`:
        first the lights at most :data:`SHADOW_MAP_MAX_RADIUS` wide, brightest first, at most
        :data:`SHADOW_MAP_MAX_SUNS`, then each wider
        one (lamp regions, wide discs) split into the fewest compact parts, at most
        :data:`SHADOW_MAP_SPLIT_PARTS` (:func:`ibrush.lighting.shadow_parts.split`, each at most
        :data:`SHADOW_MAP_MAX_PART_RADIUS` wide), its brightest parts in the remaining slots; every light or part with at least
        :data:`SHADOW_MAP_MIN_SHARE` of the brightest light's luminous power. Each as ``(direction (3,),
        radius (radians: the filter's angular radius), power (3,) (radiance x sr), cosine vectors (3, 3)
        (:func:`ibrush.lighting.shadow_parts.cosine_vectors`), U (n, 3), I (n, 3))``:
        its unshadowed and its per-vertex shadowed radiance toward ``eye`` (the page draws ``radiance -
        sum I + sum U v`` with each ``v`` from its own shadow map and ``U`` shaded at the pixel from the
        power where the part's BRDF is known there; docs/web-app.md "Wire formats"). What is not picked
        stays per vertex. Empty without such a light."""
        if not L.sharp:
            return []
        power = {id(x): float(luminance(x.power())) for x in L.sharp}
        top = max(power.values())
        keep = [x for x in L.sharp if power[id(x)] >= SHADOW_MAP_MIN_SHARE * top]
        small = sorted((x for x in keep if x.radius <= SHADOW_MAP_MAX_RADIUS), key=lambda x: -power[id(x)])
        picked = [(x, x.direction, x.radius) for x in small[:SHADOW_MAP_MAX_SUNS]]
        for x in sorted((x for x in keep if x.radius > SHADOW_MAP_MAX_RADIUS), key=lambda x: -power[id(x)]):
            left = SHADOW_MAP_MAX_LIGHTS - len(picked)
            if left <= 0:
                break
            # split as finely as the atlas allows, then map the brightest parts the slots left take
            parts = [p for p in split(x, SHADOW_MAP_SPLIT_PARTS, SHADOW_MAP_MAX_PART_RADIUS)
                     if p.share * power[id(x)] >= SHADOW_MAP_MIN_SHARE * top]
            picked += [(p.light, p.direction, p.radius) for p in parts[:left]]
        if not picked:
            return []
        q = "coarse" if stale_ok else "full"
        se = for_engine(self.loaded.engine)
        lights = [x for x, _, _ in picked]
        U = se.unshadowed(eye, lights, q)
        return [(np.asarray(d, float), float(r), np.asarray(x.power(), float), cosine_vectors(x), u,
                 se.radiance(eye, [x], q)) for (x, d, r), u in zip(picked, U)]


class WebSession:
    """See the module docstring. Not thread-safe by itself: the server serialises the calls of
    one session (an asyncio lock per session) and runs them in a worker thread."""

    def __init__(self, sid: str, folder: Path, scene_id: str):
        self.id = check_session_id(sid)
        self.folder = Path(folder)
        self.scene_id = scene_id
        self.session: Session | None = None  # once the scene is loaded (attach)
        self._camera: dict | None = None  # the page camera before the session exists
        self.created = time.time()
        self.updated = time.time()
        self.loaded = None  # runtime.LoadedScene once ready
        self.attached = False  # set last by attach(): the session is complete
        self.display: Display | None = None
        self.stroke_counter = 0
        self.drag_gesture = None  # the gesture of the rotation tool's drag in progress
        self.rotating = False  # a rotation drag is in progress (see Display.radiance)
        self.seq = 0
        self.warnings: list[str] = []
        self._save_lock = threading.Lock()
        #: why the last save failed (``None`` once one works): the page shows it, the session is read-only
        self.save_problem: str | None = None
        #: the tab (``X-Ibrush-Tab`` header) whose action runs now, named in the history entry it makes
        self.tab: str | None = None
        self.last_solve: dict = {}
        # the radiance, shadow-mapped suns and stroke results of the last state asked for (one entry each)
        self._radiance = bounded_cache(1)
        self._sun = bounded_cache(1)
        self._results = bounded_cache(1)
        self._saved_from: Path | None = None  # a folder to read once the scene is loaded (load)
        self.envs = EnvStore(self.folder)

    # ------------------------------------------------------------------ state
    @property
    def doc(self) -> Document | None:
        """A draft of the working state (a new one on every access; ``None`` before attach)."""
        return None if self.session is None else Document.of(self.session.state)

    @property
    def camera(self) -> dict | None:
        """The page camera (see :func:`ibrush.geometry.camera.from_request`)."""
        return camera_to_request(self.session.camera) if self.session is not None else self._camera

    @property
    def mesh_hash(self) -> str | None:
        return self.loaded.scene.mesh_hash if self.loaded is not None else None

    # ------------------------------------------------------------------ scene
    def attach(self, loaded) -> None:
        """Bind the loaded scene: open the saved session, or start one on the scene's default
        lighting preset."""
        self.loaded = loaded
        self.display = Display(loaded, self)
        sc = loaded.scene
        if self._saved_from is not None:
            folder, self._saved_from = self._saved_from, None
            try:
                self.session = Session.load(folder, sc, engine=loaded.engine)
                self.warnings += self.session.warnings
                self.session.scene_ref = loaded.entry.spec
                self.session.max_views = 3
            except IbrushError as exc:
                self.session = None
                keep = self.folder / f"session.unreadable-{int(time.time())}.json"
                try:  # never overwrite what could not be read
                    keep.write_bytes((self.folder / "session.json").read_bytes())
                except OSError:
                    pass
                self.warnings.append(f"the saved session could not be restored ({exc}); started afresh "
                                     f"(the old file is kept as {keep.name})")
        if self.session is None:
            L = preset(sc.default_lighting, int(sc.settings.get("l_srbfs", 162)))
            self.session = Session(sc, scene_ref=loaded.entry.spec, lighting=L, base=L,
                                   camera=camera_from_request(self._camera or camera_to_request(sc.camera)),
                                   count=L.n_grid, engine=loaded.engine, history_limit=MAX_HISTORY + 1,
                                   extra=Document(L).extra(), max_views=3)
        try:
            self.save()
        except SaveError:
            pass  # opened as it is on disk; save_problem says so, and every change is refused until a save works
        self.attached = True

    def solve(self, doc: "Document") -> "Document":
        """Re-solve ``doc``'s lighting from its strokes on its base grid (in place; returns it).
        With an imported map grouped by a mask, the strokes solve the group scales
        (:func:`envimport.solve_groups`). Refused (400, nothing changed) when the edit would take the
        painted vertices past :data:`~ibrush.web.models.MAX_PAINTED_VERTICES`: the solve's work is bounded
        before it starts."""
        painted = sum(s.n_vertices for s in doc.strokes if s.enabled)
        if painted > MAX_PAINTED_VERTICES and painted > sum(s.n_vertices for s in self.session.strokes if s.enabled):
            raise IbrushError(f"a session's lighting is solved from at most {MAX_PAINTED_VERTICES:,} painted vertices "
                              f"(the strokes' covered vertices, summed); this edit would make {painted:,}: paint "
                              "smaller strokes, or turn off or delete some", field="strokes")
        if doc.env is not None:
            env, meta = self.envs.get(doc.env)
            if meta.get("masked"):
                sol = solve_groups(self.loaded.scene, replace(env, scales=np.ones_like(env.scales)), doc.strokes,
                                   engine=self.loaded.engine)
                doc.env = EnvRef.make(doc.env.key, sol.scales)
                doc.lighting = sol.lighting
                doc.lighting.name = meta.get("name") or "imported"
                self.last_solve = {"seconds": round(float(sol.seconds), 5), "groups": int(env.n_groups),
                                   "painted": int(sum(s.n_vertices for s in doc.strokes if s.enabled))}
                return doc
        base = doc.base_lighting if doc.base_lighting is not None else doc.lighting
        L, sol = self.session.solve_strokes(doc.strokes, base=base, sharp=doc.lighting.sharp, solver=doc.solver)
        doc.lighting = L
        doc.held = False
        if sol is not None:
            self.last_solve = {"seconds": round(float(sol.seconds), 5), "painted": int(sol.n_painted),
                               "lights": int(sol.n_lights), "solver": doc.solver, "sharp": len(L.sharp)}
        return doc

    def results(self) -> dict:
        """Per-stroke results under the current lighting (:meth:`Session.stroke_results`,
        cached per state)."""
        if not self.ready or not self.session.strokes:
            return {}
        L = self.session.lighting
        key = (tuple(id(s) for s in self.session.strokes), L.centres.tobytes(), L.coeffs.tobytes(), sharp_key(L))
        return self._results.get_or_make(key, self.session.stroke_results)

    @property
    def ready(self) -> bool:
        return self.attached and self.loaded is not None and self.session is not None

    def require_ready(self):
        if not self.ready:
            raise IbrushError("the scene is still loading; wait for the progress bar to finish", field="scene")

    # ------------------------------------------------------------------ view and radiance
    def eye(self) -> np.ndarray:
        return np.asarray(self.camera["origin"], float)

    def ensure_view(self):
        self.require_ready()
        return self.display.view_transfer(self.eye(), self.session.lighting)

    def radiance(self) -> np.ndarray:
        self.require_ready()
        L = self.session.lighting
        key = (self.eye().tobytes(), L.centres.tobytes(), L.bandwidths.tobytes(), L.coeffs.tobytes(),
               sharp_key(L), bool(self.rotating))
        return self._radiance.get_or_make(key, lambda: self.display.radiance(self.eye(), L, stale_ok=self.rotating))

    def shadow_suns(self) -> list:
        """:meth:`Display.shadow_suns` for the current view and lighting (cached like :meth:`radiance`)."""
        self.require_ready()
        L = self.session.lighting
        key = (self.eye().tobytes(), sharp_key(L), bool(self.rotating))
        return self._sun.get_or_make(key, lambda: self.display.shadow_suns(self.eye(), L, stale_ok=self.rotating))

    def frame(self, dtype: str = "f32", tag: int = 0, fresh: bool = False) -> bytes:
        """The binary radiance frame (see docs/web-app.md "Wire formats")."""
        I = self.radiance()
        L = self.session.lighting
        self.seq += 1
        out = encode_frame(self.seq, I, L, dtype, (1 if fresh else 0), tag, self.shadow_suns() if L.sharp else [])
        self.loaded.warm_picking()  # once per loaded scene, after its first frame
        return out

    def refine(self, loaded) -> None:
        """Move the attached session onto ``loaded``, the same scene on a better engine (the full
        visibility replacing the coarse one, :mod:`ibrush.web.runtime`): the working state and history
        stay; every transfer, solver and cached radiance is rebuilt from the new engine when next asked."""
        self.loaded = loaded
        self.display = Display(loaded, self)
        self.session.use_engine(loaded.engine)
        for c in (self._radiance, self._sun, self._results):
            c.clear()

    # ------------------------------------------------------------------ actions and history
    def mark(self) -> tuple:
        """What :meth:`rollback` returns to (an action whose save failed is undone in memory too, and
        on disk: the names in the session folder now, so the files an action wrote before its save
        failed, an upload's photo or imported map, are removed with it)."""
        return (None if self.session is None else self.session.mark(), self.stroke_counter, self._camera,
                self.drag_gesture, self.rotating, self._folder_names())

    def rollback(self, mark: tuple) -> None:
        ses, self.stroke_counter, self._camera, self.drag_gesture, self.rotating, names = mark
        if ses is not None and self.session is not None:
            self.session.rollback(ses)
        for name in self._folder_names() - names:  # nothing on disk names them: the save that would have failed
            p = self.folder / name
            with contextlib.suppress(OSError):
                shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()

    def _folder_names(self) -> frozenset:
        try:
            return frozenset(p.name for p in self.folder.iterdir())
        except OSError:
            return frozenset()

    def apply(self, label: str, fn, gesture: str | None = None) -> None:
        """Run ``fn(draft) -> Document | None`` on a draft of the working state and commit the
        result (one history entry per label+gesture; the label names the action, its stroke as
        ``"... stroke <id>"``, and the tab that made it, :attr:`tab`, as ``" (tab <id>)"``, see
        :func:`describe`). Any exception leaves the session unchanged."""
        self.require_ready()
        if self.tab:
            label = f"{label} (tab {self.tab})"
        ses = self.session
        before = ses.state
        try:
            new = self.doc
            out = fn(new)
            new = out if out is not None else new
            if new.env is not None:  # an edit that moved the lobes (rotation) leaves the imported map
                env, meta = self.envs.get(new.env)
                nb = env.base.n
                if new.lighting.n < nb or new.lighting.centres[:nb].tobytes() != env.base.centres.tobytes():
                    if meta.get("masked"):
                        raise IbrushError("the lighting cannot be rotated while an imported map is edited by "
                                          "mask groups (undo the mask or start from a preset first)", field="env")
                    new.env = None
            ses.set_state(strokes=new.strokes, lighting=new.lighting, base=new.base_lighting, tonemap=new.tonemap,
                          extra=new.extra(), solver=new.solver, held=new.held)
        except BaseException:
            ses.set_state(strokes=before.strokes, lighting=before.lighting, base=before.base,
                          tonemap=before.tonemap, extra=dict(before.extra), solver=before.solver, held=before.held)
            raise
        ses.commit(label, gesture=gesture, force=True)
        self.save()

    def gesture_base(self, gesture: str | None) -> Document:
        """The document as it was when ``gesture`` started (the current one for a new gesture)."""
        return Document.of(self.session.gesture_base(gesture))

    def rotation_step(self, gesture: str, grab, to, final: bool) -> dict:
        """One mouse move of the rotation tool (§4.4): ``grab`` / ``to`` are ``(face, bary)``
        surface points; the first step of a gesture grabs. With ``final`` the strokes are
        re-targeted (:meth:`ibrush.session.model.Session.end_rotation`). One history entry per gesture."""
        self.require_ready()
        ses = self.session
        before = ses.state
        try:
            if self.drag_gesture != gesture or not ses.rotating:
                ses.begin_rotation((int(grab[0]), np.asarray(grab[1], float)))
                self.drag_gesture = gesture
            res = ses.rotate((int(to[0]), np.asarray(to[1], float)))

            def edit(doc: Document):
                doc.held = True  # the turned lighting is the state's (State.held)
                if final:
                    ses.end_rotation(commit=False)
                    doc.strokes = list(ses.strokes)
            self.rotating = not final
            self.apply("rotate lighting", edit, gesture)
        except BaseException:
            ses.end_rotation(retarget=False, commit=False)
            self.drag_gesture = None
            self.rotating = False
            ses.set_state(strokes=before.strokes, lighting=before.lighting, base=before.base, tonemap=before.tonemap,
                          extra=dict(before.extra), held=before.held)
            raise
        if final:
            self.drag_gesture = None
        return {"angles": res.J.tolist(), "error": float(res.error), "iterations": int(res.iterations)}

    def undo(self) -> str:
        """Undo the session's last entry, whichever tab made it (one history per session); its label."""
        self.require_ready()
        ses = self.session
        if not ses.can_undo:
            raise IbrushError("nothing to undo")
        label = ses.history[ses.history_position].label
        ses.undo()
        self.drag_gesture = None
        self.save()
        return label

    def redo(self) -> str:
        self.require_ready()
        ses = self.session
        if not ses.can_redo:
            raise IbrushError("nothing to redo")
        label = ses.history[ses.history_position + 1].label
        ses.redo()
        self.drag_gesture = None
        self.save()
        return label

    def set_camera(self, cam: dict, save: bool = True) -> None:
        camera = camera_from_request(cam)  # validates
        if self.session is not None:
            self.session.set_camera(camera)
        else:
            self._camera = dict(cam)
        if save:
            self.save()

    # ------------------------------------------------------------------ state for the page
    def public(self, catalog=None, loader=None) -> dict:
        out = {"id": self.id, "scene_id": self.scene_id, "ready": self.ready, "camera": self.camera,
               "brushes": True, "warnings": list(self.warnings) + ([self.save_problem] if self.save_problem else []),
               "saved": self.save_problem is None, "created": self.created, "updated": self.updated}
        if catalog is not None:
            try:
                out["scene_name"] = catalog.get(self.scene_id).name
            except IbrushError:
                out["scene_name"] = self.scene_id
        if loader is not None and (not self.ready or self.loaded.refining):
            p = loader.progress(self.scene_id)
            out["progress"] = p.public() if p else None
        if self.loaded is not None:
            out["scene"] = self.loaded.info()
        if self.session is not None and self.loaded is not None:
            d = self.doc
            res = self.results()
            ses = self.session
            pos = ses.history_position
            hist = ses.history
            out.update({
                "tonemap": d.tonemap.to_dict(),
                "lighting": {"n": d.lighting.n, "n_base": d.lighting.n_base, "name": d.lighting.name,
                             "sharp": len(d.lighting.sharp)},
                "solver": d.solver,
                "strokes": [painting.stroke_public(s, d.tonemap, res.get(s.id), self.loaded.scene) for s in d.strokes],
                "background": d.background is not None,
                "undo": [hist[pos].label] if ses.can_undo else [],
                "redo": [hist[pos + 1].label] if ses.can_redo else [],
                "can_undo": ses.can_undo, "can_redo": ses.can_redo,
                "last_solve": self.last_solve,
                "env": self.env_public(),
            })
        return out

    def env_public(self):
        d = self.doc
        if d is None or d.env is None:
            return None
        try:
            env, meta = self.envs.get(d.env)
        except IbrushError as exc:
            return {"error": str(exc)}

        return public(env, meta, d.env)

    # ------------------------------------------------------------------ files
    @property
    def path(self) -> Path:
        return self.folder / "session.json"

    def app_fields(self) -> dict:
        return {"id": self.id, "scene_id": self.scene_id, "created": self.created, "updated": self.updated,
                "stroke_counter": self.stroke_counter}

    def save(self) -> None:
        """Save the session (:meth:`ibrush.session.model.Session.save`: arrays, then ``session.json``,
        each atomic). Before the scene is loaded only the app's fields are written (a session
        file with no state yet, so the folder is found again after a restart). A write that fails
        is a :class:`~ibrush.core.errors.SaveError` (nothing of it left on disk) and sets
        :attr:`save_problem` until a save works; undoing the change in memory is the caller's
        (:meth:`mark` / :meth:`rollback`, as :meth:`ibrush.web.app.App.run` does)."""
        updated, self.updated = self.updated, time.time()
        with self._save_lock:
            try:
                self._save()
            except (SaveError, OSError) as exc:
                self.updated = updated
                err = exc if isinstance(exc, SaveError) else SaveError(exc)
                self.save_problem = (f"the session cannot be saved now ({err.why}): it is read-only until a save "
                                     "works again; what it shows is what is on disk")
                raise err from exc
            self.save_problem = None

    def _save(self) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        if self.session is None:
            if self._saved_from is None:
                atomic_write(self.path, json.dumps({"format": FORMAT, "version": VERSION, "app": {
                    **self.app_fields(), "camera": self._camera}}))
            return
        self.session.app = self.app_fields()
        # the steps of a drag are not fsynced (a killed server still loses nothing)
        self.session.save(self.folder, durable=not self.session.in_gesture)
        legacy = self.folder / "history.json"  # the app's history file of before version 2
        if legacy.exists():
            legacy.unlink()

    @classmethod
    def load(cls, folder: Path) -> "WebSession":
        """The session of a folder (read once its scene is loaded, :meth:`attach`): a session
        file of format ``ibrush-session`` (this app's, or the command line's) or
        ``ibrush-web-session`` version 1 (the app before version 2)."""
        folder = Path(folder)
        d = read_session_header(folder / "session.json")
        s = cls(d["id"], folder, d["scene_id"])
        s.stroke_counter = int(d.get("stroke_counter") or 0)
        s.created = float(d.get("created") or time.time())
        s.updated = float(d.get("updated") or s.created)
        if d.get("has_state"):
            s._saved_from = folder
        else:
            s._camera = d.get("camera")
        return s


_LABEL = re.compile(r"^(?P<action>.*?)(?: \(tab (?P<tab>[A-Za-z0-9_-]+)\))?$")
_STROKE = re.compile(r"\bstroke (?P<id>[A-Za-z0-9_-]+)")


def describe(label: str) -> dict:
    """A history entry's label (:meth:`WebSession.apply`) as ``{"action", "stroke", "tab"}``: what
    was done, to which stroke and by which tab (``None`` where the label does not say)."""
    m = _LABEL.match(label)
    action = m.group("action")
    st = _STROKE.search(action)
    return {"action": action, "stroke": st.group("id") if st else None, "tab": m.group("tab")}


def read_session_header(path: Path) -> dict:
    """``id``, ``scene_id``, ``created``, ``updated``, ``stroke_counter``, ``strokes`` (count),
    ``has_state`` of a session file, without loading its scene; an :class:`IbrushError` when it is
    missing, damaged or not a session of this app."""
    try:
        d = json.loads(path.read_text())
    except FileNotFoundError:
        raise IbrushError("no such session", field="session") from None
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise IbrushError(f"the session file is damaged ({exc})", file=path) from None
    if isinstance(d, dict) and d.get("format") == WEB_FORMAT:
        if d.get("version") != 1:
            raise IbrushError(f"unknown session version {d.get('version')!r}", file=path, field="version")
        doc = d.get("document") or {}
        return {**{k: d.get(k) for k in ("id", "scene_id", "created", "updated", "stroke_counter", "camera")},
                "strokes": len(doc.get("strokes", [])), "has_state": d.get("document") is not None}
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise IbrushError(f"not an ibrush session (expected format '{FORMAT}')", file=path, field="format")
    if d.get("version") not in READS:
        raise IbrushError(f"unknown session version {d.get('version')!r}", file=path, field="version")
    app = d.get("app") if isinstance(d.get("app"), dict) else {}
    if not isinstance(app.get("id"), str) or not isinstance(app.get("scene_id"), str):
        raise IbrushError("not a session of the web app (it has no app id / scene id); open it with the command "
                          "line", file=path, field="app")
    cur = d.get("current") if isinstance(d.get("current"), dict) else None
    return {**{k: app.get(k) for k in ("id", "scene_id", "created", "updated", "stroke_counter", "camera")},
            "strokes": len(cur.get("strokes", [])) if cur else 0, "has_state": cur is not None}


_preview_basis = bounded_cache(7)


def encode_frame(seq: int, I, L: Lighting, dtype: str = "f32", flags: int = 0, tag: int = 0, suns=()) -> bytes:
    """The binary radiance frame (docs/web-app.md "Wire formats") of vertex radiance ``I (n, 3)`` under
    ``L``: header, radiance in ``dtype``, the lobes, the env-map preview, each shadow-mapped sun's
    ``(direction, radius, power, cosine vectors, U, I)``. ``flags``: bit 0 the answer to a camera stop, bit 1 a preview (the
    unshadowed radiance shown while the scene loads, :class:`ibrush.web.runtime.Preview`)."""
    code, dt = DTYPES[dtype]
    prev = preview_latlong(L)
    head = FRAME_MAGIC + struct.pack("<11I", seq, len(I), code, L.n, prev.shape[0], prev.shape[1], flags,
                                     int(tag) & 0xFFFFFFFF, L.n_base, len(suns), 0)

    def arr(a):
        b = np.ascontiguousarray(np.nan_to_num(a, nan=0.0, posinf=6e4 if code == 2 else 3e38), dt).tobytes()
        return b + b"\0" * ((-len(b)) % 4)

    lobes = np.concatenate([L.centres, L.bandwidths[:, None], L.coeffs], 1).astype("<f4").tobytes()
    pv = np.ascontiguousarray(np.minimum(prev, 6e4), "<f2").tobytes()
    pv += b"\0" * ((-len(pv)) % 4)
    out = head + arr(I) + lobes + pv
    for d, r, p, cv, U, Iv in suns:  # each shadow-mapped sun (or part): direction, angular radius, power,
        cv = np.asarray(cv, float).reshape(3, 3)   # the channels' cosine vectors, U, I
        rec = [*d, r, *p, 0.0] + [v for c in range(3) for v in (*cv[c], 0.0)]
        out += np.array(rec, "<f4").tobytes() + arr(U) + arr(Iv)
    return out


def preview_frame(pv, dtype: str = "f32") -> bytes:
    """The frame of a loading scene's :class:`ibrush.web.runtime.Preview` (flags bit 1, sequence 0)."""
    return encode_frame(0, pv.radiance, pv.lighting, dtype, 2)


def preview_latlong(L: Lighting, height: int = PREVIEW_HEIGHT) -> np.ndarray:
    """The env map as a small Mitsuba-convention lat-long image ``(H, 2H, 3)`` float32: the same
    lobe sum as :meth:`Lighting.to_latlong`, with the SRBF matrix of the basis cached (a lighting
    change is then one small matrix product)."""
    def basis():
        d = sphere.latlong_pixel_directions(height, 2 * height).reshape(-1, 3)
        return srbf.evaluate(d, L.centres, L.bandwidths).astype(np.float32)

    G = _preview_basis.get_or_make((L.centres.tobytes(), L.bandwidths.tobytes(), height), basis)
    img = np.maximum(G @ np.asarray(L.coeffs, np.float32), 0.0).reshape(height, 2 * height, 3)
    if L.sharp:  # power-preserving splats (a sun lands in one bright texel of the preview)
        img = img + L.sharp_latlong(height).astype(np.float32)
    return img


def sharp_key(L: Lighting) -> tuple:
    """What identifies a lighting's sharp lights for the radiance cache (geometry and radiance)."""
    return tuple((s.kind, s.direction.tobytes(), float(s.radius), s.radiance.tobytes()[:4096],
                  float(s.radiance.sum()), None if s.rotation is None else s.rotation.tobytes()) for s in L.sharp)
