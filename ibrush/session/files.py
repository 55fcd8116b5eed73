"""A design session's files: ``ibrush-session`` versions 1 and 2, and the web app's ``ibrush-web-session``
version 1 folders (read only).

:func:`save` writes a folder (or a ``.json`` path) with ``session.json`` (format ``ibrush-session``,
version 2) and one ``session.<generation>.npz`` of arrays (stroke vertex ids, weights, polylines;
lighting lobes; region lights' pixels). The npz is written first under a new generation name, then
the JSON (the commit point, which names the npz and its SHA-256), then older npz files are
removed; every write is atomic (:func:`ibrush.core.cache.atomic_write`), so a crash at any point leaves
a loadable session. Once the arrays of the history below its last entry reach :data:`SPLIT_BYTES` they
go to a ``session.<generation>.history.npz`` of their own, rewritten only when that part changes.
:func:`load` reads versions 1 and 2, and the web app's folders of before version 2 (format
``ibrush-web-session`` version 1 with ``history.json``), into a :class:`Saved` (what
:meth:`ibrush.session.model.Session.load` builds a session from), and raises
:class:`~ibrush.core.errors.IbrushError` with a clear message for a missing, corrupt ("checksum mismatch"),
foreign-mesh or unknown-version session.

:meth:`ibrush.session.model.Session.save` / ``load`` / ``to_json_and_arrays`` are the faces of this
module; ``session`` arguments here are a :class:`~ibrush.session.model.Session` (its public state and
history are what is read).
"""
from __future__ import annotations

import contextlib
import hashlib
import io
import json
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..core.cache import atomic_write
from ..core.errors import IbrushError, SaveError, check_format, read_user_json, read_user_text
from ..core.tonemap import ToneMap
from ..geometry.camera import Camera, from_request
from ..geometry.scene import load_scene
from ..lighting.model import Lighting, preset
from ..lighting.sharp import SharpLight
from ..solver.registry import check_solver
from ..strokes.files import strokes_from_dict
from ..strokes.painting import recover_on_mesh, recovery_warning
from ..strokes.record import Stroke
from .state import State, extra_items

FORMAT = "ibrush-session"
VERSION = 2
#: the versions :func:`load` reads
READS = (1, 2)
#: the web app's session format before it used this module (read only, :func:`_load_web_v1`)
WEB_FORMAT = "ibrush-web-session"
JSON_NAME = "session.json"
#: history arrays (below the last entry) from which :func:`save` keeps them in a file of their own
SPLIT_BYTES = 1 << 20


@dataclass
class Saved:
    """What a session file holds: the ``scene`` (loaded or checked against the file's mesh hash), how to
    load it again (``scene_ref``; ``None``: the session's default), the ``camera`` (``None``: the scene's),
    the solver settings ``count`` and ``diffuse_exponent`` (``None``: the default), ``history_limit``, the
    front end's ``app`` fields, the working state ``current``, the committed states ``history`` (oldest
    first; ``None``: a new session whose only state is ``current``) and ``position`` in it, the
    ``generation`` of the arrays files, and ``warnings`` (what could not be restored; the session itself
    is intact)."""

    scene: object
    scene_ref: str | None
    camera: Camera | None
    count: int
    diffuse_exponent: float | None
    history_limit: int
    app: dict | None
    current: State
    history: list | None
    position: int = 0
    generation: int = 0
    warnings: list = field(default_factory=list)


@dataclass
class SaveMemo:
    """What a session keeps between its saves: the last ``generation`` written (a save never reuses one that
    is on disk) and ``history``, the split history arrays file it wrote last (``(json path, the states it
    holds, file name, SHA-256)``), reused while the history below the last entry is the same."""

    generation: int = 0
    history: tuple | None = None


def document(session) -> tuple[dict, dict, set]:
    """The session as a JSON-ready dict (format :data:`FORMAT`, version :data:`VERSION`), a dict of numpy
    arrays, and the keys of the arrays first met in the history below its last entry (they change only
    when a new entry is pushed, see :func:`save`). Each stroke, lighting and region light is stored once,
    whatever the number of states that share it."""
    history_states = session.history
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

    def lkey(L: Lighting) -> str:
        if id(L) not in light_keys:
            k = f"l{len(light_meta)}"
            light_keys[id(L)] = k
            light_meta[k] = {"name": L.name, "n_base": L.n_base, "sharp": [skey_sharp(x) for x in L.sharp]}
            arrays[f"{k}.centres"] = L.centres
            arrays[f"{k}.bandwidths"] = L.bandwidths
            arrays[f"{k}.coeffs"] = L.coeffs
        return light_keys[id(L)]

    def region_key(pixels, radiance) -> str:
        """The npz key of one (pixels, radiance) pair of arrays, stored once."""
        k = (id(pixels), id(radiance))
        if k not in region_keys:
            rk = f"r{len(region_keys)}"
            region_keys[k] = rk
            arrays[f"{rk}.pixels"] = pixels
            arrays[f"{rk}.radiance"] = radiance
        return region_keys[k]

    def skey_sharp(x) -> dict:
        """A sharp light's JSON; a region's pixel arrays go to the npz once (shared by rotations),
        a scaled region (:meth:`SharpLight.scaled`) as its source's arrays and a ``scale``."""
        m = x.to_dict()
        if x.kind == "region":
            src = x.scaled_from
            if src is not None and src[0].shape == x.radiance.shape:
                m["arrays"] = region_key(x.pixels, src[0])
                m["scale"] = [float(v) for v in src[1]]
            else:
                m["arrays"] = region_key(x.pixels, x.radiance)
            del m["pixels"], m["radiance"]
        return m

    def entry(h: State) -> dict:
        return {"label": h.label, "strokes": [skey(s) for s in h.strokes], "lighting": lkey(h.lighting),
                "base": None if h.base is None else lkey(h.base), "tonemap": h.tonemap.to_dict(),
                "extra": dict(h.extra), "solver": h.solver, **({"held": True} if h.held else {})}

    history = [entry(h) for h in history_states[:-1]]
    old_keys = set(arrays)
    history.append(entry(history_states[-1]))
    current = entry(session.state)
    del current["label"]
    d = {"format": FORMAT, "version": VERSION,
         "scene": {"ref": session.scene_ref, "name": session.scene.name, "mesh_hash": session.mesh_hash,
                   "n_vertices": session.scene.n_vertices},
         "camera": session.camera.to_dict(), "tonemap": session.tonemap.to_dict(),
         "solver": {"count": session.count, "diffuse_exponent": session.diffuse_exponent,
                    "kind": session.solver_kind},
         "history_limit": session.history_limit,
         "strokes": stroke_meta, "lightings": light_meta, "history": history, "position": session.history_position,
         "current": current, "app": session.app}
    return d, arrays, old_keys


def save(session, path, memo: "SaveMemo", *, durable: bool = True) -> Path:
    """Save to a folder (``path/session.json`` + arrays files) or to a ``.json`` path
    (``name.json`` + ``name.<gen>.npz`` beside it). Atomic; returns the JSON path.

    The arrays go to ``<stem>.<gen>.npz``; once those of the history below its last entry reach
    :data:`SPLIT_BYTES` they go to ``<stem>.<gen>.history.npz`` instead, rewritten only when
    that part changed (a new entry; not the steps of a gesture, an undo or a camera change), so
    an autosave per mouse move stays small. Arrays files are written
    under new names before the JSON that names them with their SHA-256 (the commit point);
    files no longer named are removed after; a write that fails removes what this save wrote and
    raises :class:`~ibrush.core.errors.SaveError` (the session on disk is the one before). ``durable=False`` skips the fsyncs (atomic still;
    :func:`ibrush.core.cache.atomic_path`). ``memo``: what the session keeps between its saves
    (:class:`SaveMemo`, updated here)."""
    jpath = _json_path(path)
    jpath.parent.mkdir(parents=True, exist_ok=True)
    d, arrays, old_keys = document(session)
    memo.generation += 1
    existing = _npz_files(jpath)
    if existing:  # never reuse a generation that is on disk
        memo.generation = max(memo.generation, max(existing.values()) + 1)
    gen = memo.generation
    old = session.history[:-1]
    hist_name = None
    written, memo_before = [], memo.history
    try:
        if sum(arrays[k].nbytes for k in old_keys) >= SPLIT_BYTES:
            saved = memo.history
            if (saved is not None and saved[0] == jpath and len(saved[1]) == len(old)
                    and all(x is y for x, y in zip(saved[1], old)) and (jpath.parent / saved[2]).exists()):
                hist_name, hist_sha = saved[2], saved[3]
            else:
                hist_name = f"{jpath.stem}.{gen:06d}.history.npz"
                data = _npz_bytes({k: arrays[k] for k in old_keys})
                atomic_write(jpath.parent / hist_name, data, durable)
                written.append(hist_name)
                hist_sha = hashlib.sha256(data).hexdigest()
                memo.history = (jpath, list(old), hist_name, hist_sha)
            d["history_arrays"] = hist_name
            d["history_arrays_sha256"] = hist_sha
        npz_name = f"{jpath.stem}.{gen:06d}.npz"
        data = _npz_bytes({k: v for k, v in arrays.items() if hist_name is None or k not in old_keys})
        atomic_write(jpath.parent / npz_name, data, durable)
        written.append(npz_name)
        d["arrays"] = npz_name
        d["arrays_sha256"] = hashlib.sha256(data).hexdigest()
        d["generation"] = gen
        atomic_write(jpath, json.dumps(d), durable)
    except OSError as exc:  # the JSON still names the files before: this save leaves nothing behind
        for name in written:
            with contextlib.suppress(OSError):
                (jpath.parent / name).unlink()
        memo.history = memo_before
        raise SaveError(exc) from exc
    for name in existing:  # after the commit point: what fails here is left for the next save
        if name not in (npz_name, hist_name):
            with contextlib.suppress(OSError):
                (jpath.parent / name).unlink()
    return jpath


def load(path, scene=None) -> Saved:
    """Read a saved session (a folder or its ``session.json``; formats :data:`FORMAT` versions :data:`READS`
    and :data:`WEB_FORMAT` version 1): a :class:`Saved`. ``scene`` defaults to loading the session's scene
    reference; either way its mesh hash must match. Raises :class:`IbrushError` on any problem."""
    jpath = _json_path(path)
    text = read_user_text(jpath, "session")
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise IbrushError(f"session file is corrupt (malformed JSON: {exc})", file=jpath) from None

    if isinstance(d, dict) and d.get("format") == WEB_FORMAT:
        return _load_web_v1(jpath, d, scene)
    check_format(d, FORMAT, READS, "session", jpath)
    if "current" not in d and isinstance(d.get("app"), dict):
        raise IbrushError("the session has no saved state yet (its scene never finished loading in the app)",
                          file=jpath, field="current")
    arrays = {}
    for name_key in ("arrays", "history_arrays"):
        if name_key == "history_arrays" and name_key not in d:
            continue  # version 1: one arrays file
        try:
            npz_path = jpath.parent / str(d[name_key])
            data = npz_path.read_bytes()
        except KeyError:
            raise IbrushError("session file is corrupt (no arrays file named)", file=jpath,
                              field=name_key) from None
        except OSError:
            raise IbrushError(f"session arrays file '{d.get(name_key)}' is missing", file=jpath,
                              field=name_key) from None
        if hashlib.sha256(data).hexdigest() != d.get(f"{name_key}_sha256"):
            raise IbrushError(f"session arrays file '{d[name_key]}' is corrupt (checksum mismatch)", file=jpath,
                              field=name_key)
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as z:
                arrays.update({k: z[k] for k in z.files})
        except Exception as exc:  # zipfile / format errors
            raise IbrushError(f"session arrays file is corrupt ({type(exc).__name__}: {exc})", file=jpath,
                              field=name_key) from None
    try:
        sd = d["scene"]
        if scene is None:
            scene = load_scene(sd["ref"])
        other = scene.mesh_hash != sd["mesh_hash"]  # strokes re-covered from their points, or refused
        strokes = {}
        for k, m in d["strokes"].items():
            strokes[k] = Stroke(m["id"], arrays[f"{k}.vertex_ids"], arrays[f"{k}.weights"], m["color"], m["brush"],
                                Camera.from_dict(m["camera"]), arrays[f"{k}.points"], m["radius"],
                                m["radius_units"], m["enabled"], arrays[f"{k}.faces"], arrays.get(f"{k}.screen"))
            if not other and len(strokes[k].vertex_ids) and int(strokes[k].vertex_ids.max()) >= scene.n_vertices:
                raise IbrushError(f"stroke '{m['id']}': vertex ids outside the mesh", file=jpath,
                                  field=f"strokes.{k}")
        warnings = _recover(scene, strokes, sd["mesh_hash"], jpath, "scene.mesh_hash") if other else []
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
        tm0 = ToneMap.from_dict(d["tonemap"])

        kind0 = check_solver(solver.get("kind", "paper"), jpath, "solver.kind")

        def state(h, label=""):
            b = h.get("base")
            tm = ToneMap.from_dict(h["tonemap"]) if h.get("tonemap") is not None else tm0
            if not isinstance(h.get("extra", {}), dict):
                raise IbrushError("'extra' must be an object", file=jpath, field="history.extra")
            return State(tuple(strokes[x] for x in h["strokes"]), lights[h["lighting"]], label,
                         None if b is None else lights[b], tm, extra_items(h.get("extra")),
                         check_solver(h.get("solver", kind0), jpath, "history.solver"), h.get("held") is True)

        cur = state(d["current"])
        history = [state(h, h["label"]) for h in d["history"]]
        pos = int(d["position"])
        if not 0 <= pos < len(history):
            raise IbrushError("history position out of range", file=jpath, field="position")
        # share identical objects with the history entry, so that the session's `dirty` is exact
        top = history[pos]
        if [x.key() for x in cur.strokes] == [x.key() for x in top.strokes]:
            cur = replace(cur, strokes=top.strokes)
        if d["current"]["lighting"] == d["history"][pos]["lighting"]:
            cur = replace(cur, lighting=top.lighting)
        if d["current"].get("base") == d["history"][pos].get("base"):
            cur = replace(cur, base=top.base)
        de = solver.get("diffuse_exponent")
        return Saved(scene, sd.get("ref"), Camera.from_dict(d["camera"]), int(solver.get("count", 162)),
                     None if de is None else float(de), int(d.get("history_limit", 200)),
                     d.get("app") if isinstance(d.get("app"), dict) else None, cur, history, pos,
                     int(d.get("generation", 0)), warnings=warnings)
    except IbrushError:
        raise
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise IbrushError(f"session file is corrupt ({type(exc).__name__}: {exc})", file=jpath) from None



def _recover(scene, strokes: dict, saved_hash: str, jpath, field, moves_only: bool = False) -> list:
    """Strokes (a dict, replaced in place) of a session saved on another preparation of ``scene``'s
    mesh, re-covered from their points and cameras (:func:`ibrush.strokes.painting.recover_on_mesh`):
    the one warning saying so (with ``moves_only``: how far each moved), or an :class:`IbrushError`
    when they cannot be placed on this mesh."""
    keys = list(strokes)
    try:
        placed, moves = recover_on_mesh(scene, [strokes[k] for k in keys])
    except IbrushError as exc:
        raise IbrushError(f"{exc.message} (session mesh_hash {saved_hash[:12]}..., scene '{scene.name}' has "
                          f"{scene.mesh_hash[:12]}...)", file=jpath, field=field) from None
    strokes.update(zip(keys, placed))
    return moves if moves_only else [recovery_warning(scene, placed, moves)]


def _load_sharp(m, arrays, regions, jpath, field):
    """A sharp light of a saved session; region pixel arrays come from the npz, one frozen copy
    per region key shared by every history state that holds it."""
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
    out = SharpLight("region", radiance=base.radiance, name=light.name, height=base.height, width=base.width,
                     pixels=base.pixels, rotation=light.rotation, quadrature=light.quadrature)
    if "scale" in m:  # a scaled region: its source's arrays times a per-light RGB scale
        try:
            scale = np.asarray(m["scale"], np.float64)
        except (TypeError, ValueError):
            scale = np.array([np.nan])
        if scale.shape != (3,) or not np.isfinite(scale).all() or (scale < 0).any():
            raise IbrushError("must be 3 finite non-negative numbers", file=jpath, field=f"{field}.scale")
        out = out.scaled(scale)
    return out


def _json_path(path) -> Path:
    p = Path(path)
    return p if p.suffix.lower() == ".json" else p / JSON_NAME


def _npz_files(jpath: Path) -> dict:
    """The arrays files of the session ``jpath`` on disk: ``{file name: generation}``."""
    pat = re.compile(re.escape(jpath.stem) + r"\.(\d{6})(\.history)?\.npz$")
    out = {}
    if jpath.parent.exists():
        for f in jpath.parent.iterdir():
            m = pat.match(f.name)
            if m:
                out[f.name] = int(m.group(1))
    return out


def _npz_bytes(arrays: dict) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


# ----------------------------------------------------------------------------- the app's folders of before version 2
def web_scene_ref(scene_id: str, file=None) -> str:
    """What :func:`ibrush.geometry.scene.load_scene` takes for a scene id of the web app's catalog
    (:mod:`ibrush.web.catalog`): ``builtin:NAME`` is the catalog's name ``NAME``; scenes from
    ``ibrush serve``'s folders and arguments (``dirK:...``, ``arg:K``) are known only to that
    server, so the scene must be given."""
    if isinstance(scene_id, str) and scene_id.startswith("builtin:"):
        return scene_id.split(":", 1)[1]
    raise IbrushError(f"the session's scene '{scene_id}' came from a folder or argument of 'ibrush serve'; "
                      "give the scene file as well (ibrush solve SCENE SESSION, ibrush validate SCENE --lighting SESSION)",
                      file=file, field="scene_id")


def _load_web_v1(jpath: Path, d: dict, scene=None) -> Saved:
    """A session folder the web app saved before it used this module: ``session.json``
    (format ``ibrush-web-session`` version 1: ``document`` = lighting, tone map, strokes with
    their coverage, background, next stroke id, base lighting, imported map) and ``history.json``
    (the undo and redo stacks, ``[label, document]`` each). The documents become the history
    (undo entries oldest first, then the current one, then the redo entries); the page camera
    becomes the session's camera; the app's fields go to its ``app`` and each state's ``extra``."""
    check_format(d, WEB_FORMAT, 1, "web session", jpath)
    try:
        if scene is None:
            scene = load_scene(web_scene_ref(d["scene_id"], jpath))
        mh = d.get("mesh_hash")
        other = bool(mh) and mh != scene.mesh_hash  # strokes re-covered from their points, or refused
        undo, redo, warnings = [], [], []
        hp = jpath.parent / "history.json"
        if hp.exists():
            try:
                h = read_user_json(hp, "session history")
                check_format(h, WEB_FORMAT + "-history", 1, "web session history", hp)
                undo, redo = list(h.get("undo", [])), list(h.get("redo", []))
            except IbrushError as exc:
                warnings.append(f"the undo history could not be read ({exc}); the document is intact")
        strokes_seen: dict = {}
        lights_seen: dict = {}
        moves: list = []  # per re-covered stroke (placed), how far it moved
        placed: list = []
        head = {"format": "ibrush-strokes", "version": 1,
                "scene": {"name": scene.name, "mesh_hash": scene.mesh_hash, "n_vertices": scene.n_vertices}}

        def stroke(sd):
            k = json.dumps(sd, sort_keys=True)
            if k not in strokes_seen:
                if other:  # the ids are another mesh's: placed by its points (_recover)
                    sd = {x: v for x, v in sd.items() if x not in ("vertices", "weights", "faces")}
                    sd["vertices"], sd["weights"] = [0], [1.0]
                st = strokes_from_dict({**head, "strokes": [sd]}, scene, file=jpath)[0][0]
                if other:
                    one = {k: st}
                    moves.append(_recover(scene, one, mh, jpath, "mesh_hash", moves_only=True)[0])
                    st = one[k]
                    placed.append(st)
                strokes_seen[k] = st
            return strokes_seen[k]

        def lighting(ld):
            k = json.dumps(ld, sort_keys=True)
            if k not in lights_seen:
                lights_seen[k] = Lighting.from_dict(ld, file=jpath)
            return lights_seen[k]

        def state(doc, label):
            bg = doc.get("background")
            if bg is not None and (not isinstance(bg, str) or not re.fullmatch(r"background-[0-9a-f]{12}\.png", bg)):
                raise IbrushError("bad background file name", file=jpath, field="document.background")
            base = doc.get("base_lighting")
            return State(tuple(stroke(x) for x in doc.get("strokes", [])), lighting(doc["lighting"]), label,
                         None if base is None else lighting(base), ToneMap.from_dict(doc.get("tonemap", {})),
                         extra_items({"background": bg, "next_stroke_id": int(doc.get("next_stroke_id", 1)),
                                 "env": doc.get("env")}))

        cam = d.get("camera")
        camera = from_request(cam) if isinstance(cam, dict) else None
        app = {"id": d.get("id"), "scene_id": d.get("scene_id"), "created": d.get("created"),
               "updated": d.get("updated"), "stroke_counter": int(d.get("stroke_counter", 0)),
               "converted_from": f"{WEB_FORMAT} 1"}
        if d.get("document") is None:  # saved before its scene ever loaded

            L = preset(scene.default_lighting, int(scene.settings.get("l_srbfs", 162)))
            return Saved(scene, None, camera, L.n_grid, None, 201, app, State((), L, "start", L), None,
                         warnings=warnings)
        cur = state(d["document"], "")
        try:
            docs = [doc for _, doc in undo]
            labels = [str(label) for label, _ in undo]
            hist = ([state(docs[0], "start")] if docs else []) + [state(docs[i], labels[i - 1])
                                                                 for i in range(1, len(docs))]
            hist.append(State(*(cur.strokes, cur.lighting, labels[-1] if labels else "start", cur.base, cur.tonemap,
                                cur.extra)))
            pos = len(hist) - 1
            hist += [state(doc, str(label)) for label, doc in reversed(redo)]
        except (IbrushError, KeyError, TypeError, ValueError, IndexError) as exc:
            warnings.append(f"the undo history could not be restored ({exc})")
            hist, pos = [State(cur.strokes, cur.lighting, "start", cur.base, cur.tonemap, cur.extra)], 0
        if moves:
            warnings.append(recovery_warning(scene, placed, moves))
        base = cur.base
        count = (base.n_base if base is not None and base.n_base else 162)
        return Saved(scene, None, camera, count, None, 201, app, hist[pos], hist, pos, warnings=warnings)
    except IbrushError:
        raise
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        raise IbrushError(f"session file is corrupt ({type(exc).__name__}: {exc})", file=jpath) from None
