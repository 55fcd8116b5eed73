"""A design session: scene, strokes, lighting, view and tone-map settings, with undo / redo and
cheap, crash-safe saving. The command line (``ibrush validate --lighting SESSION``, ``ibrush solve
SESSION``) and the web app (:mod:`ibrush.web.state`, one per browser tab, autosaved after every
change) use this one model, so a session gives the same lighting, per-stroke results and image
everywhere.

State and history
-----------------
The *working state* (:class:`State`) is the strokes, the lighting, the *base* lighting, the tone
map and a few front-end fields (``extra``: the app's background photograph, imported map and
next stroke id). Every edit changes it and by default commits it to the history
(``commit=False`` lets the UI update a stroke on every mouse move and commit once at mouse-up
with :meth:`Session.commit`). Commits that carry the same ``gesture`` id as the previous commit
amend that history entry instead of adding one, so a whole mouse gesture (painting a stroke,
dragging it, rotating the lighting) is one undo step; :meth:`Session.gesture_base` is the state
before the gesture. :meth:`Session.undo` first discards uncommitted changes, then steps back one
committed state; :meth:`Session.redo` steps forward. The camera is a view setting, saved but not
part of the history. Strokes are immutable (:class:`ibrush.strokes.record.Stroke`) and lightings are
copied on entry, so history states share them and the history is small (at most
``history_limit`` states, oldest dropped).

The *base* lighting is what the session shows when no stroke is enabled (a preset, an imported
map), and its first ``n_base`` lobes are the solver's grid; rotations rotate it with the
lighting. Without a base (``base=None``) the grid is the uniform one of ``count`` lobes and the
scene's default lighting is shown when nothing is painted.

Editing strokes re-solves the lighting (``solve=True``, the default) with the session's
:class:`ibrush.solver.paper.Solver` (one per base grid), which caches per-view transfer and per-stroke
sums, so an edit costs a solve (milliseconds), not a view rebuild. A rotation (:meth:`begin_rotation`,
:meth:`rotate`, :meth:`end_rotation` for the rotation tool, :meth:`rotate_lighting` for the light
sphere) rotates the lighting; because the next solve re-fits all strokes, the end of a rotation
by default re-targets every enabled stroke to the brush-weighted mean colour it shows over its
reachable vertices (:meth:`ibrush.solver.paper.Solver.rendered`), so painting after a rotation keeps it.
:meth:`Session.stroke_results` reports every stroke under the current lighting by that same rule.

Files
-----
:meth:`Session.save` and :meth:`Session.load` are the faces of :mod:`ibrush.session.files` (``ibrush-session``
version 2 folders written atomically, versions 1 and 2 and the web app's ``ibrush-web-session`` version 1
folders read, every problem an :class:`~ibrush.core.errors.IbrushError`); one history entry is a
:class:`ibrush.session.state.State`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.cache import bounded_cache
from ..core.errors import IbrushError
from ..core.tonemap import ToneMap
from ..engine.pipeline import engine_for, render_prt, write_image
from ..geometry.camera import Camera
from ..geometry.scene import SCENES_DIR
from ..lighting.model import Lighting, preset
from ..solver.paper import DIFFUSE_EXPONENT
from ..solver.registry import check_solver, grid_key, make_solver, solver_key, solver_made
from ..solver.rotation import RotationDrag
from ..strokes.dragging import move_stroke
from ..strokes.painting import from_screen
from ..strokes.record import Stroke
from . import files
from .files import FORMAT, JSON_NAME, READS, SPLIT_BYTES, VERSION, WEB_FORMAT, web_scene_ref  # noqa: F401 (re-exported)
from .state import State, extra_items, same_state

_KEEP = object()


class Session:
    """One design session (see the module docstring).

    Parameters
    ----------
    scene : Scene
    scene_ref : str, optional
        How to load the scene again (a TOML path, ``builtin:NAME``, a name in ``scenes/``);
        saved in the session file. Defaults to ``scene.source`` or the scene's name.
    lighting : Lighting, optional
        Initial lighting (default: ``base``, else the scene's default preset on ``count`` lobes).
    base : Lighting, optional
        The base lighting (module docstring); ``None`` (default): the uniform grid of ``count``.
    camera, tonemap : optional
        The current view (default: the scene camera) and display settings (default ``ToneMap()``).
    count, diffuse_exponent : solver settings (:class:`ibrush.solver.paper.Solver`).
    solver : str
        ``"paper"`` (default) or ``"multiscale"`` (:mod:`ibrush.solver.registry`): the solver of the
        initial state (:meth:`set_solver` changes it as an undoable edit).
    history_limit : int
        Committed states kept.
    autosave : path, optional
        Save to this folder after every committed change (and every undo / redo).
    app : dict, optional
        Front-end metadata saved with the session as it is (JSON values; the web app keeps its
        session id, catalog scene id, times and stroke counter there).
    """

    def __init__(self, scene, *, scene_ref: str | None = None, lighting: Lighting | None = None,
                 camera: Camera | None = None, tonemap: ToneMap | None = None, count: int = 162,
                 diffuse_exponent: float | None = None, history_limit: int = 200, autosave=None, engine=None,
                 base: Lighting | None = None, extra: dict | None = None, app: dict | None = None,
                 max_views: int = 4, solver: str = "paper"):
        self.scene = scene
        self.scene_ref = scene_ref or _default_ref(scene)
        self.camera = camera or scene.camera
        self.count = int(count)

        self.diffuse_exponent = DIFFUSE_EXPONENT if diffuse_exponent is None else float(diffuse_exponent)
        self.history_limit = int(history_limit)
        self.autosave = Path(autosave) if autosave else None
        self.app = dict(app or {})
        self.max_views = int(max_views)
        self._engine = engine
        self._solvers = bounded_cache(2)  # base-grid key -> Solver
        self._last_solver = None  # the solver used last (view_transfer shows any lighting with it)
        self.last_solution = None
        self._rotation = None
        self._rotation_base = None
        self._gesture = None
        self._saves = files.SaveMemo()  # generation and split history of the last save
        #: what :meth:`load` could not restore (the session itself is intact)
        self.warnings: list[str] = []
        if lighting is None:
            if base is not None:
                lighting = base
            else:
                lighting = preset(scene.default_lighting, self.count)
        self._strokes: tuple = ()
        self._lighting = lighting.copy()
        self._base = None if base is None else (self._lighting if base is lighting else base.copy())
        self._tonemap = tonemap or ToneMap()
        self._extra = extra_items(extra)
        self._solver_kind = check_solver(solver)
        self._held = False  # the lighting was turned, not solved (State.held)
        self._history: list[State] = [self._state("start")]
        self._pos = 0

    # ------------------------------------------------------------------ basics
    @property
    def mesh_hash(self) -> str:
        return self.scene.mesh_hash

    @property
    def strokes(self) -> tuple:
        return self._strokes

    @property
    def lighting(self) -> Lighting:
        return self._lighting

    @property
    def base(self) -> Lighting | None:
        return self._base

    @property
    def tonemap(self) -> ToneMap:
        return self._tonemap

    @tonemap.setter
    def tonemap(self, tm: ToneMap) -> None:
        self._tonemap = tm

    @property
    def extra(self) -> dict:
        """The front-end fields of the working state (a copy)."""
        return dict(self._extra)

    @property
    def engine(self):
        if self._engine is None:
            self._engine = engine_for(self.scene, progress=False)
        return self._engine

    def use_engine(self, engine) -> None:
        """Work on ``engine`` from now on (the same scene's, better: the full visibility after a coarse
        one): the solvers and views built on the old one are dropped (a rotation drag in progress ends on
        it); state and history stay."""
        self._engine = engine
        self._solvers.clear()
        self._last_solver = None

    def _state(self, label: str = "") -> State:
        return State(self._strokes, self._lighting, label, self._base, self._tonemap, self._extra, self._solver_kind,
                     self._held)

    @property
    def state(self) -> State:
        """The working state (:class:`State`, label empty)."""
        return self._state()

    @property
    def solver_kind(self) -> str:
        """The solver of the working state: ``"paper"`` or ``"multiscale"`` (:mod:`ibrush.solver.registry`)."""
        return self._solver_kind

    def solver_for(self, base: Lighting | None, kind: str | None = None):
        """The solver of ``kind`` (default: the working state's, :attr:`solver_kind`): the paper's
        :class:`~ibrush.solver.paper.Solver` whose grid is ``base``'s first ``n_base`` lobes (the uniform
        grid of ``count`` for ``None``), or the one :class:`~ibrush.solver.registry.MultiscaleFront` of the
        session (its dictionary does not depend on the base); the two most recent are kept."""
        kind = self._solver_kind if kind is None else kind
        key = solver_key(kind, base, self.count)
        sv = self._solvers.get(key)
        if sv is None:
            sv = make_solver(kind, self.scene, self.engine, count=self.count, base=base,
                             diffuse_exponent=self.diffuse_exponent, max_views=self.max_views)
            self._solvers[key] = sv
        self._last_solver = sv
        return sv

    def solver_settings(self) -> dict:
        """What reproduces this session's solves elsewhere (the stroke file's ``solver``): the
        solver kind, the lobe count, the diffuse exponent, with a base lighting its grid, and the
        sharp lights the user set or imported (``fixed``: the solves fit around them)."""
        out = {"solver": self._solver_kind, "count": self.count, "diffuse_exponent": self.diffuse_exponent}
        if self._base is not None:
            nb = self._base.n_grid
            out["count"] = nb
            out["base"] = {"centres": self._base.centres[:nb].tolist(), "bandwidths": self._base.bandwidths[:nb].tolist()}
        fixed = [x.to_dict() for x in self._lighting.sharp if not solver_made(x)]
        if fixed:  # the sun the strokes are solved around travels with them (issue 23)
            out["fixed"] = fixed
        return out

    @property
    def solver(self):
        """The solver of the current base grid (:meth:`solver_for`)."""
        return self.solver_for(self._base)

    def stroke(self, stroke_id) -> Stroke:
        for s in self._strokes:
            if s.id == stroke_id:
                return s
        raise IbrushError(f"no stroke with id '{stroke_id}'", field="id")

    def view_transfer(self, eye, lighting: Lighting | None = None):
        """The display's :class:`~ibrush.engine.transfer.ViewTransfer` of ``lighting`` (default: the
        current one) from ``eye`` (a ``(3,)`` world point): from the solver of that lighting's grid
        when one is at hand, else from the most recently used solver (any lighting can be shown
        from any solver's cached transfer samples), so a rotation drag builds no new view."""
        L = lighting or self._lighting
        sv = self._solvers.get(grid_key(L)) or self._last_solver or self.solver
        return sv.view_transfer(np.asarray(eye, np.float64), L)

    def radiance(self, camera=None) -> np.ndarray:
        """Vertex radiance ``(n_vertices, 3)`` float32 toward ``camera`` (default: the session's)."""
        return self.solver.radiance((camera or self.camera).origin, self._lighting)

    def stroke_results(self, lighting: Lighting | None = None) -> dict:
        """How ``lighting`` (default: the current one) renders every stroke from its own camera:
        ``{stroke id: StrokeResult}`` by :meth:`ibrush.solver.paper.Solver.result` (the one residual
        function: brush-weighted mean and RMS error over the stroke's reachable vertices; its
        ``rendered`` is the colour :meth:`retarget` gives). The app's stroke list and ``ibrush
        solve SESSION`` both report this."""
        L = lighting or self._lighting
        return {r.id: r for r in self.solver.results(self._strokes, L)}

    def render(self, camera=None, *, spp: int = 4):
        """The PRT image of the current lighting from ``camera`` (default: the session's):
        :func:`ibrush.engine.pipeline.render_prt` (a :class:`~ibrush.engine.pipeline.Rendered`)."""
        return render_prt(self.scene, self._lighting, camera or self.camera, engine=self.engine, spp=spp)

    def write_render(self, path, camera=None) -> Path:
        """Write :meth:`render` tone-mapped with the session's tone map (``.png``) or linear
        (``.exr``), as :func:`ibrush.engine.pipeline.write_image` does; the app's ``export/render.png``
        and ``ibrush solve SESSION``'s ``render.png`` are this."""
        cam = camera or self.camera
        return write_image(path, self.render(cam), self.scene.with_camera(cam), self._tonemap)

    # ------------------------------------------------------------------ history
    @property
    def dirty(self) -> bool:
        """True when the working state differs from the current history entry."""
        return not same_state(self._state(), self._history[self._pos])

    @property
    def can_undo(self) -> bool:
        return self.dirty or self._pos > 0

    @property
    def can_redo(self) -> bool:
        return not self.dirty and self._pos < len(self._history) - 1

    def history_labels(self) -> list[str]:
        return [h.label for h in self._history]

    @property
    def history_position(self) -> int:
        return self._pos

    @property
    def history(self) -> list:
        """The committed states (:class:`State`), oldest first; :attr:`history_position` is current."""
        return list(self._history)

    @property
    def in_gesture(self) -> bool:
        """The last commit carried a gesture id (a later commit with it amends that entry)."""
        return self._gesture is not None

    def _amending(self, gesture) -> bool:
        return (gesture is not None and gesture == self._gesture and self._pos > 0
                and self._pos == len(self._history) - 1)

    def gesture_base(self, gesture=None) -> State:
        """The state before ``gesture`` started (the working state for a new gesture)."""
        return self._history[self._pos - 1] if self._amending(gesture) else self._state()

    def commit(self, label: str = "edit", *, gesture=None, force: bool = False) -> bool:
        """Push the working state onto the history (if it changed, or always with ``force``);
        drops the redo branch. With the ``gesture`` of the previous commit the top entry is
        replaced instead (one entry per gesture, its first label kept). Autosaves when the
        session has an ``autosave`` folder. Returns whether the history changed."""
        amend = self._amending(gesture)
        changed = self.dirty
        if not (changed or force):
            self._gesture = gesture
            return False
        if amend:
            self._history[self._pos] = self._state(self._history[self._pos].label)
        else:
            del self._history[self._pos + 1:]
            self._history.append(self._state(label))
            if len(self._history) > self.history_limit:
                drop = len(self._history) - self.history_limit
                del self._history[:drop]
            self._pos = len(self._history) - 1
        self._gesture = gesture
        if self.autosave:
            self.save(self.autosave)
        return True

    def mark(self) -> tuple:
        """What :meth:`rollback` returns to: the working state, the camera, the history and the
        position in it (a front end undoes a change whose save failed)."""
        return self._state(), self.camera, list(self._history), self._pos, self._gesture

    def rollback(self, mark: tuple) -> None:
        """Return to a :meth:`mark` (the committed entries after it are dropped)."""
        st, self.camera, self._history, self._pos, gesture = mark
        self._restore(st)
        self._gesture = gesture

    def _restore(self, st: State):
        self._strokes = st.strokes
        self._lighting = st.lighting
        self._base = st.base
        self._tonemap = st.tonemap
        self._extra = st.extra
        self._solver_kind = st.solver
        self._held = st.held
        self._rotation = None
        self._gesture = None

    def undo(self) -> bool:
        if self.dirty:
            self._restore(self._history[self._pos])
        elif self._pos > 0:
            self._pos -= 1
            self._restore(self._history[self._pos])
        else:
            return False
        if self.autosave:
            self.save(self.autosave)
        return True

    def redo(self) -> bool:
        if not self.can_redo:
            return False
        self._pos += 1
        self._restore(self._history[self._pos])
        if self.autosave:
            self.save(self.autosave)
        return True

    # ------------------------------------------------------------------ edits
    @property
    def held(self) -> bool:
        """The working lighting was turned by a rotation and is kept as it is (:attr:`State.held`)."""
        return self._held

    def set_state(self, *, strokes=_KEEP, lighting=_KEEP, base=_KEEP, tonemap=_KEEP, extra=_KEEP,
                  solver=_KEEP, held=_KEEP) -> None:
        """Replace parts of the working state (uncommitted): what a front end does after
        building an edit elsewhere (the web app's actions)."""
        if strokes is not _KEEP:
            self._strokes = tuple(strokes)
        if lighting is not _KEEP:
            self._lighting = lighting
        if base is not _KEEP:
            self._base = base
        if tonemap is not _KEEP:
            self._tonemap = tonemap
        if extra is not _KEEP:
            self._extra = extra_items(extra)
        if solver is not _KEEP:
            self._solver_kind = check_solver(solver)
        if held is not _KEEP:
            self._held = bool(held)

    def set_solver(self, kind: str, *, solve: bool = True, commit: bool = True):
        """Solve the strokes with the solver ``kind`` from now on (``"paper"`` or ``"multiscale"``,
        :mod:`ibrush.solver.registry`): an edit of the working state (re-solved with ``solve``, committed as
        one history entry ``"solver KIND"`` with ``commit``). Returns the solution (or ``None``)."""
        self._solver_kind = check_solver(kind)
        sol = self.solve(commit=False) if solve and self._strokes else None
        if commit:
            self.commit(f"solver {kind}")
        return sol

    def _set_strokes(self, strokes, label, *, solve: bool, commit: bool):
        self._strokes = tuple(strokes)
        sol = self.solve(commit=False) if solve else None
        if commit:
            self.commit(label)
        return sol

    def add_stroke(self, stroke: Stroke, *, solve: bool = True, commit: bool = True):
        """Append a stroke (or replace the stroke with the same id) and re-solve.
        Returns the :class:`~ibrush.solver.paper.Solution` (``None`` with ``solve=False``)."""
        rest = [s for s in self._strokes if s.id != stroke.id]
        if len(rest) == len(self._strokes):
            return self._set_strokes(rest + [stroke], f"paint {stroke.id}", solve=solve, commit=commit)
        return self.replace_stroke(stroke, solve=solve, commit=commit)

    def replace_stroke(self, stroke: Stroke, *, solve: bool = True, commit: bool = True, label: str | None = None):
        self.stroke(stroke.id)  # must exist
        new = [stroke if s.id == stroke.id else s for s in self._strokes]
        return self._set_strokes(new, label or f"edit {stroke.id}", solve=solve, commit=commit)

    def remove_stroke(self, stroke_id, *, solve: bool = True, commit: bool = True):
        self.stroke(stroke_id)
        return self._set_strokes([s for s in self._strokes if s.id != stroke_id], f"delete {stroke_id}",
                                 solve=solve, commit=commit)

    def paint(self, screen_points, color, brush: str = "diffuse", *, radius: float = 8.0, camera=None,
              stroke_id: str | None = None, solve: bool = True, commit: bool = True):
        """Paint from the screen of ``camera`` (default: the session's): builds the stroke with
        :func:`ibrush.strokes.painting.from_screen` and adds it (re-painting ``stroke_id`` replaces it, so
        the UI can grow a stroke on every mouse move with ``commit=False``)."""
        st = from_screen(self.scene, camera or self.camera, screen_points, color, brush, radius=radius, id=stroke_id)
        return self.add_stroke(st, solve=solve, commit=commit)

    def recolor(self, stroke_id, color, **kw):
        """Change a stroke's HDR colour (paper §3.2)."""
        return self.replace_stroke(self.stroke(stroke_id).recolored(color), label=f"recolor {stroke_id}", **kw)

    def set_brush(self, stroke_id, brush: str, **kw):
        return self.replace_stroke(self.stroke(stroke_id).with_brush(brush), label=f"brush {stroke_id}", **kw)

    def set_enabled(self, stroke_id, enabled: bool, **kw):
        return self.replace_stroke(self.stroke(stroke_id).with_enabled(enabled),
                                   label=f"{'enable' if enabled else 'disable'} {stroke_id}", **kw)

    def move_stroke(self, stroke_id, grab: int, target, *, camera=None, **kw):
        """Drag a stroke's edge ``grab`` to the surface point ``target`` (paper §4.3,
        :func:`ibrush.strokes.dragging.move_stroke`)."""
        st = move_stroke(self.scene, self.stroke(stroke_id), grab, target, camera=camera or self.camera)
        return self.replace_stroke(st, label=f"move {stroke_id}", **kw)

    def solve_strokes(self, strokes, base=_KEEP, sharp=None, solver: str | None = None):
        """Solve ``strokes`` on ``base``'s grid (default: the session's) with the solver ``solver``
        (default: :attr:`solver_kind`) without changing the session: ``(lighting, solution)``.
        With a base and no enabled stroke the lighting is a copy of the base (``solution``
        reports the strokes, ``None`` without strokes). A solved lighting carries copies of the
        ``sharp`` lights the user placed (every solver fits its lobes around them; the
        multi-scale solve takes what they give each stroke off its colour first); the sharp lights a
        multi-scale solve made before (:func:`ibrush.solver.registry.solver_made`) are replaced by the
        new solve's."""
        base = self._base if base is _KEEP else base
        strokes = tuple(strokes)
        sv = self.solver_for(base, solver)
        if base is not None and not any(s.enabled and s.n_vertices for s in strokes):
            L = base.copy()
            L.sharp = [x for x in L.sharp if not solver_made(x)]
            return L, (sv.solve(strokes) if strokes else None)
        sol = sv.solve(strokes, fixed=[x for x in (sharp or []) if not solver_made(x)])
        L = sol.lighting  # the user's sharp lights (copies) first, then those the solver made
        if base is not None:
            L.name = "painted"
        return L, sol

    def solve(self, *, commit: bool = True):
        """Re-solve the lighting from the current strokes (:meth:`solve_strokes`); the sharp lights
        the user placed or imported stay as they are (the solve fits the lobes)."""
        L, sol = self.solve_strokes(self._strokes, sharp=self._lighting.sharp)
        self._lighting = L
        self._held = False
        self.last_solution = sol
        if commit:
            self.commit("solve")
        return sol

    def set_lighting(self, lighting: Lighting, label: str = "lighting", *, commit: bool = True,
                     base: bool = False) -> None:
        """Make ``lighting`` current (copied); with ``base=True`` it also becomes the base
        lighting (start over from a preset or an imported map)."""
        self._lighting = lighting.copy()
        if base:
            self._base = self._lighting
        if commit:
            self.commit(label)

    def set_camera(self, camera: Camera) -> None:
        self.camera = camera

    def set_tonemap(self, tonemap: ToneMap, label: str = "exposure", *, commit: bool = False, gesture=None) -> None:
        """Change the tone map (part of the state, so undoable once committed)."""
        self._tonemap = tonemap
        if commit:
            self.commit(label, gesture=gesture, force=True)

    # ------------------------------------------------------------------ rotation (§4.4)
    def retarget(self, strokes=None, lighting: Lighting | None = None) -> tuple:
        """``strokes`` (default: the current ones) with every enabled stroke recoloured to the
        mean colour it renders under ``lighting`` (default: the current one) from its own camera,
        over its reachable vertices (:meth:`ibrush.solver.paper.Solver.rendered`; negative parts to 0)."""
        L = lighting or self._lighting
        out = []
        for s in (self._strokes if strokes is None else strokes):
            if s.enabled and s.n_vertices:
                out.append(s.recolored(np.maximum(self.solver.rendered(s, L), 0.0)))
            else:
                out.append(s)
        return tuple(out)

    def rotate_lighting(self, R, *, gesture=None, final: bool = True, retarget: bool = True,
                        label: str = "rotate lighting") -> None:
        """Rotate the lighting (and the base) by the 3x3 rotation ``R``, relative to the state
        before ``gesture`` (the light-sphere drag sends the whole rotation at every step). With
        ``final`` the strokes are re-targeted (:meth:`retarget`). Commits with ``gesture``."""
        start = self.gesture_base(gesture)
        self._lighting = start.lighting.rotated(R)
        self._held = True
        if start.base is not None:
            self._base = start.base.rotated(R)
        if final and retarget and self._strokes:
            self._strokes = self.retarget()
        self.commit(label, gesture=gesture, force=True)

    def begin_rotation(self, grabbed):
        """Grab a surface point (vertex id or ``(face, bary)``) with the rotation tool."""
        self._rotation = RotationDrag(self.engine, np.asarray(self.camera.origin, np.float64), self._lighting,
                                      grabbed)
        self._rotation_base = self._base
        return self._rotation

    @property
    def rotating(self) -> bool:
        """A rotation-tool drag is in progress (between :meth:`begin_rotation` and :meth:`end_rotation`)."""
        return self._rotation is not None

    def rotate(self, cursor, iterations: int | None = None):
        """Per mouse move: rotate so the radiance under ``cursor`` stays the grabbed one.
        Updates the working lighting and base (uncommitted); returns the
        :class:`~ibrush.solver.rotation.RotationStep`."""
        if self._rotation is None:
            raise IbrushError("no rotation in progress (call begin_rotation first)", field="rotation")
        step = self._rotation.drag(cursor, iterations)
        self._lighting = step.lighting
        self._held = True
        if self._rotation_base is not None:
            self._base = self._rotation_base.rotated(step.R)
        return step

    def end_rotation(self, *, retarget: bool = True, commit: bool = True, gesture=None,
                     label: str = "rotate") -> None:
        """Finish the drag. With ``retarget``, every enabled stroke is recoloured to the mean
        colour it renders under the rotated lighting (:meth:`retarget`), so that later solves
        keep the rotation."""
        self._rotation = None
        self._rotation_base = None
        if retarget and self._strokes:
            self._strokes = self.retarget()
        if commit:
            self.commit(label, gesture=gesture)

    # ------------------------------------------------------------------ files
    def to_json_and_arrays(self) -> tuple[dict, dict]:
        """The session as a JSON-ready dict plus a dict of numpy arrays (:func:`ibrush.session.files.document`)."""
        d, arrays, _ = files.document(self)
        return d, arrays

    def save(self, path, *, durable: bool = True) -> Path:
        """Save to a folder (``path/session.json`` + arrays files) or to a ``.json`` path
        (``name.json`` + ``name.<gen>.npz`` beside it); atomic, ``durable=False`` skips the fsyncs
        (:func:`ibrush.session.files.save`). Returns the JSON path."""
        return files.save(self, path, self._saves, durable=durable)

    @classmethod
    def load(cls, path, scene=None, *, engine=None, autosave=None) -> "Session":
        """Load a saved session (:func:`ibrush.session.files.load`: ``ibrush-session`` 1 and 2, the web
        app's ``ibrush-web-session`` 1). ``scene`` defaults to loading the session's scene reference;
        either way its mesh hash must match. Raises :class:`IbrushError` on any problem."""
        saved = files.load(path, scene)
        cur = saved.current
        # with a history, the state is restored from it below; without, the base is the state's
        s = cls(saved.scene, scene_ref=saved.scene_ref, lighting=cur.lighting,
                base=cur.base if saved.history is None else None, camera=saved.camera, tonemap=cur.tonemap,
                count=saved.count, diffuse_exponent=saved.diffuse_exponent, history_limit=saved.history_limit,
                autosave=autosave, engine=engine, app=saved.app)
        if saved.history is not None:
            s._history = list(saved.history)
            s._pos = saved.position
            s._restore(cur)
        s._saves.generation = saved.generation
        s.warnings = list(saved.warnings)
        return s


def _default_ref(scene) -> str:
    src = getattr(scene, "source", "") or ""
    if src.startswith("builtin:"):
        return src

    cand = SCENES_DIR / f"{scene.name}.toml"
    if cand.exists():
        return str(cand)
    return src or scene.name
