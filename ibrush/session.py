"""A design session: scene, strokes, lighting, view and tone-map settings, with undo / redo and
cheap, crash-safe saving (the web app keeps one per browser tab and autosaves after every change).

State and history
-----------------
The *working state* is ``(strokes, lighting)``; every edit changes it, and by default commits
it to the history (``commit=False`` lets the UI update a stroke on every mouse move and commit
once at mouse-up with :meth:`Session.commit`). :meth:`Session.undo` first discards uncommitted
changes, then steps back one committed state; :meth:`Session.redo` steps forward. The camera and
the tone map are view settings, saved but not part of the history. Strokes are immutable
(:class:`ibrush.strokes.Stroke`) and lightings are copied on entry, so history states share
them and the history is small (at most ``history_limit`` states, oldest dropped).

Editing strokes re-solves the lighting (``solve=True``, the default) with the session's
:class:`ibrush.solve.Solver`, which caches per-view transfer and per-stroke sums, so an edit
costs a solve (milliseconds), not a view rebuild. A rotation drag (:meth:`begin_rotation`,
:meth:`rotate`, :meth:`end_rotation`) rotates the lighting; because the next solve re-fits all
strokes, :meth:`end_rotation` by default re-targets every stroke to the colour it shows under the
rotated lighting, so painting after a rotation keeps it.

Files
-----
:meth:`Session.save` writes a folder (or a ``.json`` path) with ``session.json`` and one
``session.<generation>.npz`` of arrays (stroke vertex ids, weights, polylines; lighting lobes).
The npz is written first under a new generation name, then the JSON (the commit point, which
names the npz and its SHA-256), then older npz files are removed; every write is atomic, so a
crash at any point leaves a loadable session. :meth:`Session.load` raises
:class:`~ibrush.errors.IbrushError` with a clear message for a missing, corrupt, foreign-mesh
or unknown-version session.
"""
from __future__ import annotations

import hashlib
import io
import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .camera import Camera
from .cache import atomic_write
from .errors import IbrushError
from .lighting import Lighting
from .strokes import Stroke
from .tonemap import ToneMap

FORMAT = "ibrush-session"
VERSION = 1
JSON_NAME = "session.json"


@dataclass(frozen=True)
class State:
    """One history entry: the strokes (in order), the lighting, and what made it."""

    strokes: tuple
    lighting: Lighting
    label: str = ""


def _same_state(a: State, b: State) -> bool:
    return (len(a.strokes) == len(b.strokes) and all(x is y for x, y in zip(a.strokes, b.strokes))
            and a.lighting is b.lighting)


class Session:
    """One design session (see the module docstring).

    Parameters
    ----------
    scene : Scene
    scene_ref : str, optional
        How to load the scene again (a TOML path, ``builtin:NAME``, a name in ``scenes/``);
        saved in the session file. Defaults to ``scene.source`` or the scene's name.
    lighting : Lighting, optional
        Initial lighting (default: the scene's default preset on ``count`` lobes).
    camera, tonemap : optional
        The current view (default: the scene camera) and display settings (default ``ToneMap()``).
    count, diffuse_exponent : solver settings (:class:`ibrush.solve.Solver`).
    history_limit : int
        Committed states kept.
    autosave : path, optional
        Save to this folder after every committed change.
    """

    def __init__(self, scene, *, scene_ref: str | None = None, lighting: Lighting | None = None,
                 camera: Camera | None = None, tonemap: ToneMap | None = None, count: int = 162,
                 diffuse_exponent: float | None = None, history_limit: int = 200, autosave=None, engine=None):
        self.scene = scene
        self.scene_ref = scene_ref or _default_ref(scene)
        self.camera = camera or scene.camera
        self.tonemap = tonemap or ToneMap()
        self.count = int(count)
        from .solve import DIFFUSE_EXPONENT

        self.diffuse_exponent = DIFFUSE_EXPONENT if diffuse_exponent is None else float(diffuse_exponent)
        self.history_limit = int(history_limit)
        self.autosave = Path(autosave) if autosave else None
        self._engine = engine
        self._solver = None
        self.last_solution = None
        self._rotation = None
        self._generation = 0
        if lighting is None:
            from .lighting import preset

            lighting = preset(scene.default_lighting, self.count)
        self._strokes: tuple = ()
        self._lighting = lighting.copy()
        self._history: list[State] = [State((), self._lighting, "start")]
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
    def solver(self):
        if self._solver is None:
            from .solve import Solver

            self._solver = Solver(self.scene, self._engine, count=self.count,
                                  diffuse_exponent=self.diffuse_exponent)
        return self._solver

    def stroke(self, stroke_id) -> Stroke:
        for s in self._strokes:
            if s.id == stroke_id:
                return s
        raise IbrushError(f"no stroke with id '{stroke_id}'", field="id")

    def radiance(self, camera=None) -> np.ndarray:
        """Vertex radiance ``(n_vertices, 3)`` float32 toward ``camera`` (default: the session's)."""
        return self.solver.radiance((camera or self.camera).origin, self._lighting)

    # ------------------------------------------------------------------ history
    @property
    def dirty(self) -> bool:
        """True when the working state differs from the current history entry."""
        return not _same_state(State(self._strokes, self._lighting), self._history[self._pos])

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

    def commit(self, label: str = "edit") -> bool:
        """Push the working state onto the history (if it changed); drops the redo branch.
        Autosaves when the session has an ``autosave`` folder. Returns whether it pushed."""
        if not self.dirty:
            return False
        del self._history[self._pos + 1:]
        self._history.append(State(self._strokes, self._lighting, label))
        if len(self._history) > self.history_limit:
            drop = len(self._history) - self.history_limit
            del self._history[:drop]
        self._pos = len(self._history) - 1
        if self.autosave:
            self.save(self.autosave)
        return True

    def _restore(self, st: State):
        self._strokes = st.strokes
        self._lighting = st.lighting
        self._rotation = None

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
    def _set_strokes(self, strokes, label, *, solve: bool, commit: bool):
        self._strokes = tuple(strokes)
        sol = self.solve(commit=False) if solve else None
        if commit:
            self.commit(label)
        return sol

    def add_stroke(self, stroke: Stroke, *, solve: bool = True, commit: bool = True):
        """Append a stroke (or replace the stroke with the same id) and re-solve.
        Returns the :class:`~ibrush.solve.Solution` (``None`` with ``solve=False``)."""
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
        :func:`ibrush.strokes.from_screen` and adds it (re-painting ``stroke_id`` replaces it, so
        the UI can grow a stroke on every mouse move with ``commit=False``)."""
        from .strokes import from_screen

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
        :func:`ibrush.strokes.move_stroke`)."""
        from .strokes import move_stroke

        st = move_stroke(self.scene, self.stroke(stroke_id), grab, target, camera=camera or self.camera)
        return self.replace_stroke(st, label=f"move {stroke_id}", **kw)

    def solve(self, *, commit: bool = True):
        """Re-solve the lighting from the current strokes."""
        sol = self.solver.solve(self._strokes)
        # the solve fits the lobes; the sharp lights the user placed or imported stay as they are
        sol.lighting.sharp = [x.copy() for x in self._lighting.sharp]
        self._lighting = sol.lighting
        self.last_solution = sol
        if commit:
            self.commit("solve")
        return sol

    def set_lighting(self, lighting: Lighting, label: str = "lighting", *, commit: bool = True) -> None:
        self._lighting = lighting.copy()
        if commit:
            self.commit(label)

    def set_camera(self, camera: Camera) -> None:
        self.camera = camera

    def set_tonemap(self, tonemap: ToneMap) -> None:
        self.tonemap = tonemap

    # ------------------------------------------------------------------ rotation (§4.4)
    def begin_rotation(self, grabbed):
        """Grab a surface point (vertex id or ``(face, bary)``) with the rotation tool."""
        from .rotation import RotationDrag

        self._rotation = RotationDrag(self.solver.engine, self.camera.origin, self._lighting, grabbed)
        return self._rotation

    def rotate(self, cursor, iterations: int | None = None):
        """Per mouse move: rotate so the radiance under ``cursor`` stays the grabbed one.
        Updates the working lighting (uncommitted); returns the :class:`~ibrush.rotation.RotationStep`."""
        if self._rotation is None:
            raise IbrushError("no rotation in progress (call begin_rotation first)", field="rotation")
        step = self._rotation.drag(cursor, iterations)
        self._lighting = step.lighting
        return step

    def end_rotation(self, *, retarget: bool = True, commit: bool = True) -> None:
        """Finish the drag. With ``retarget``, every enabled stroke is recoloured to the mean
        colour it renders under the rotated lighting (:meth:`ibrush.solve.Solver.rendered`), so
        that later solves keep the rotation."""
        self._rotation = None
        if retarget and self._strokes:
            new = []
            for s in self._strokes:
                if s.enabled and s.n_vertices:
                    new.append(s.recolored(np.maximum(self.solver.rendered(s, self._lighting), 0.0)))
                else:
                    new.append(s)
            self._strokes = tuple(new)
        if commit:
            self.commit("rotate")

    # ------------------------------------------------------------------ files
    def to_json_and_arrays(self) -> tuple[dict, dict]:
        """The session as a JSON-ready dict plus a dict of numpy arrays (see :meth:`save`)."""
        arrays: dict[str, np.ndarray] = {}
        stroke_keys: dict[int, str] = {}
        stroke_meta: dict[str, dict] = {}
        light_keys: dict[int, str] = {}
        light_meta: dict[str, dict] = {}

        def skey(s: Stroke) -> str:
            if id(s) not in stroke_keys:
                k = f"s{len(stroke_meta)}"
                stroke_keys[id(s)] = k
                stroke_meta[k] = {"id": s.id, "brush": s.brush, "color": s.color.tolist(), "camera": s.camera.to_dict(),
                                  "radius": s.radius, "radius_units": s.radius_units, "enabled": s.enabled}
                arrays[f"{k}.vertex_ids"] = s.vertex_ids
                arrays[f"{k}.weights"] = s.weights
                arrays[f"{k}.points"] = s.points
                arrays[f"{k}.faces"] = s.faces
                if s.screen is not None:
                    arrays[f"{k}.screen"] = s.screen
            return stroke_keys[id(s)]

        region_keys: dict = {}
        region_arrays: dict = {}

        def lkey(L: Lighting) -> str:
            if id(L) not in light_keys:
                k = f"l{len(light_meta)}"
                light_keys[id(L)] = k
                light_meta[k] = {"name": L.name, "n_base": L.n_base, "sharp": [skey_sharp(x) for x in L.sharp]}
                arrays[f"{k}.centres"] = L.centres
                arrays[f"{k}.bandwidths"] = L.bandwidths
                arrays[f"{k}.coeffs"] = L.coeffs
            return light_keys[id(L)]

        def skey_sharp(x) -> dict:
            """A sharp light's JSON; a region's pixel arrays go to the npz once (shared by rotations)."""
            m = x.to_dict()
            if x.kind == "region":
                if id(x.pixels) not in region_keys:
                    rk = f"r{len(region_keys)}"
                    region_keys[id(x.pixels)] = rk
                    arrays[f"{rk}.pixels"] = x.pixels
                    arrays[f"{rk}.radiance"] = x.radiance
                    region_arrays[rk] = x.radiance
                rk = region_keys[id(x.pixels)]
                if region_arrays[rk] is not x.radiance:       # same pixels, other radiance (scaled)
                    rk = f"{rk}s{len(region_arrays)}"
                    arrays[f"{rk}.pixels"] = x.pixels
                    arrays[f"{rk}.radiance"] = x.radiance
                    region_arrays[rk] = x.radiance
                del m["pixels"], m["radiance"]
                m["arrays"] = rk
            return m

        history = [{"label": h.label, "strokes": [skey(s) for s in h.strokes], "lighting": lkey(h.lighting)}
                   for h in self._history]
        current = {"strokes": [skey(s) for s in self._strokes], "lighting": lkey(self._lighting)}
        d = {"format": FORMAT, "version": VERSION,
             "scene": {"ref": self.scene_ref, "name": self.scene.name, "mesh_hash": self.mesh_hash,
                       "n_vertices": self.scene.n_vertices},
             "camera": self.camera.to_dict(), "tonemap": self.tonemap.to_dict(),
             "solver": {"count": self.count, "diffuse_exponent": self.diffuse_exponent},
             "history_limit": self.history_limit,
             "strokes": stroke_meta, "lightings": light_meta, "history": history, "position": self._pos,
             "current": current}
        return d, arrays

    def save(self, path) -> Path:
        """Save to a folder (``path/session.json`` + ``path/session.<gen>.npz``) or to a ``.json``
        path (``name.json`` + ``name.<gen>.npz`` beside it). Atomic; returns the JSON path."""
        jpath = _json_path(path)
        jpath.parent.mkdir(parents=True, exist_ok=True)
        d, arrays = self.to_json_and_arrays()
        self._generation += 1
        # never reuse a generation that is on disk
        existing = _npz_generations(jpath)
        if existing:
            self._generation = max(self._generation, max(existing) + 1)
        npz_name = f"{jpath.stem}.{self._generation:06d}.npz"
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        data = buf.getvalue()
        atomic_write(jpath.parent / npz_name, data)
        d["arrays"] = npz_name
        d["arrays_sha256"] = hashlib.sha256(data).hexdigest()
        d["generation"] = self._generation
        atomic_write(jpath, json.dumps(d))
        for g in existing:
            if g != self._generation:
                try:
                    (jpath.parent / f"{jpath.stem}.{g:06d}.npz").unlink()
                except FileNotFoundError:
                    pass
        return jpath

    @classmethod
    def load(cls, path, scene=None, *, engine=None, autosave=None) -> "Session":
        """Load a saved session. ``scene`` defaults to loading the session's scene reference;
        either way its mesh hash must match. Raises :class:`IbrushError` on any problem."""
        jpath = _json_path(path)
        try:
            text = jpath.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise IbrushError("session file does not exist", file=jpath) from None
        except (OSError, UnicodeDecodeError) as exc:
            raise IbrushError(f"session file is unreadable ({exc})", file=jpath) from None
        try:
            d = json.loads(text)
        except json.JSONDecodeError as exc:
            raise IbrushError(f"session file is corrupt (malformed JSON: {exc})", file=jpath) from None
        from .errors import check_format

        check_format(d, FORMAT, VERSION, "session", jpath)
        try:
            npz_path = jpath.parent / str(d["arrays"])
            data = npz_path.read_bytes()
        except KeyError:
            raise IbrushError("session file is corrupt (no arrays file named)", file=jpath, field="arrays") from None
        except OSError:
            raise IbrushError(f"session arrays file '{d.get('arrays')}' is missing", file=jpath, field="arrays") from None
        if hashlib.sha256(data).hexdigest() != d.get("arrays_sha256"):
            raise IbrushError(f"session arrays file '{d['arrays']}' is corrupt (checksum mismatch)", file=jpath,
                              field="arrays")
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except Exception as exc:  # zipfile / format errors
            raise IbrushError(f"session arrays file is corrupt ({type(exc).__name__}: {exc})", file=jpath,
                              field="arrays") from None
        try:
            sd = d["scene"]
            if scene is None:
                from .scene import load_scene

                scene = load_scene(sd["ref"])
            if scene.mesh_hash != sd["mesh_hash"]:
                raise IbrushError(f"the session belongs to another mesh (session mesh_hash {sd['mesh_hash'][:12]}..., "
                                  f"scene '{scene.name}' has {scene.mesh_hash[:12]}...)", file=jpath,
                                  field="scene.mesh_hash")
            strokes = {}
            for k, m in d["strokes"].items():
                strokes[k] = Stroke(m["id"], arrays[f"{k}.vertex_ids"], arrays[f"{k}.weights"], m["color"], m["brush"],
                                    Camera.from_dict(m["camera"]), arrays[f"{k}.points"], m["radius"],
                                    m["radius_units"], m["enabled"], arrays[f"{k}.faces"], arrays.get(f"{k}.screen"))
                if len(strokes[k].vertex_ids) and int(strokes[k].vertex_ids.max()) >= scene.n_vertices:
                    raise IbrushError(f"stroke '{m['id']}': vertex ids outside the mesh", file=jpath,
                                      field=f"strokes.{k}")
            lights = {}
            regions: dict = {}
            for k, m in d["lightings"].items():
                lights[k] = Lighting.from_dict({"format": "ibrush-lighting", "version": 1, "name": m["name"],
                                                "n_base": m["n_base"], "centres": arrays[f"{k}.centres"].tolist(),
                                                "bandwidths": arrays[f"{k}.bandwidths"].tolist(),
                                                "coeffs": arrays[f"{k}.coeffs"].tolist()}, file=jpath)
                lights[k].sharp = [_load_sharp(x, arrays, regions, jpath, f"lightings.{k}.sharp[{i}]")
                                   for i, x in enumerate(m.get("sharp", []))]
            solver = d.get("solver", {})
            s = cls(scene, scene_ref=sd.get("ref"), lighting=lights[d["current"]["lighting"]],
                    camera=Camera.from_dict(d["camera"]), tonemap=ToneMap.from_dict(d["tonemap"]),
                    count=int(solver.get("count", 162)), diffuse_exponent=solver.get("diffuse_exponent"),
                    history_limit=int(d.get("history_limit", 200)), autosave=autosave, engine=engine)
            s._history = [State(tuple(strokes[x] for x in h["strokes"]), lights[h["lighting"]], h["label"])
                          for h in d["history"]]
            s._pos = int(d["position"])
            if not 0 <= s._pos < len(s._history):
                raise IbrushError("history position out of range", file=jpath, field="position")
            s._strokes = tuple(strokes[x] for x in d["current"]["strokes"])
            s._lighting = lights[d["current"]["lighting"]]
            # share identical objects with the history entry, so that `dirty` is exact
            top = s._history[s._pos]
            if [x.key() for x in s._strokes] == [x.key() for x in top.strokes]:
                s._strokes = top.strokes
            if d["current"]["lighting"] == _light_key_of(d, s._pos):
                s._lighting = top.lighting
            s._generation = int(d.get("generation", 0))
            return s
        except IbrushError:
            raise
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise IbrushError(f"session file is corrupt ({type(exc).__name__}: {exc})", file=jpath) from None


def _light_key_of(d, pos):
    return d["history"][pos]["lighting"]


def _default_ref(scene) -> str:
    src = getattr(scene, "source", "") or ""
    if src.startswith("builtin:"):
        return src
    from .scene import SCENES_DIR

    cand = SCENES_DIR / f"{scene.name}.toml"
    if cand.exists():
        return str(cand)
    return src or scene.name


def _load_sharp(m, arrays, regions, jpath, field):
    """A sharp light of a saved session; region pixel arrays come from the npz, one frozen copy
    per region key shared by every history state that holds it."""
    from .sharplight import SharpLight

    if not isinstance(m, dict):
        raise IbrushError("each sharp light must be an object", file=jpath, field=field)
    if m.get("kind") != "region":
        return SharpLight.from_dict(m, jpath, field)
    rk = str(m.get("arrays"))
    if rk not in regions:
        if f"{rk}.pixels" not in arrays or f"{rk}.radiance" not in arrays:
            raise IbrushError(f"region arrays '{rk}' missing from the arrays file", file=jpath, field=field)
        regions[rk] = SharpLight.from_dict({**m, "pixels": arrays[f"{rk}.pixels"],
                                            "radiance": arrays[f"{rk}.radiance"], "rotation": np.eye(3)},
                                           jpath, field)
    base = regions[rk]
    light = SharpLight.from_dict({**m, "pixels": base.pixels[:1], "radiance": base.radiance[:1]}, jpath, field)
    return SharpLight("region", radiance=base.radiance, name=light.name, height=base.height, width=base.width,
                      pixels=base.pixels, rotation=light.rotation)


def _json_path(path) -> Path:
    p = Path(path)
    return p if p.suffix.lower() == ".json" else p / JSON_NAME


def _npz_generations(jpath: Path) -> list[int]:
    pat = re.compile(re.escape(jpath.stem) + r"\.(\d{6})\.npz$")
    out = []
    if jpath.parent.exists():
        for f in jpath.parent.iterdir():
            m = pat.match(f.name)
            if m:
                out.append(int(m.group(1)))
    return out
