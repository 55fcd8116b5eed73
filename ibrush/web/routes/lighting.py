"""The lighting: get it, start over from a preset, rotate it (the light sphere drag, and the
rotation tool of §4.4 that keeps the radiance under the cursor), start from an uploaded HDR map
and group that map's L-SRBFs by a painted mask (:mod:`ibrush.web.envedit`)."""
from __future__ import annotations

from pathlib import Path

import anyio
import numpy as np
from fastapi import APIRouter, File, UploadFile
from fastapi.responses import Response

from ...core.cancel import deadline
from ...core.errors import IbrushError
from ...lighting.model import preset
from ...solver.keylight import KeyLightSearch
from ..app import NotFound, NotReady
from ..envedit import EnvRef, apply_mask, import_map, overlay_png
from ..models import (
    MAX_BACKGROUND_BYTES,
    MAX_ENVMAP_BYTES,
    MAX_ENVMAP_PIXELS,
    MAX_IMAGE_PIXELS,
    KeyLightIn,
    PresetIn,
    RotateIn,
    RotateToolIn,
    SolverIn,
)
from ..state import Document
from .common import AppDep, read_upload, ready

router = APIRouter()


@router.get("/api/sessions/{sid}/lighting", summary="The current lighting (ibrush-lighting JSON)")
async def lighting(state: AppDep, sid: str):
    s = state.get(sid)
    if not s.ready:
        raise NotReady("the scene is still loading")
    return s.doc.lighting.to_dict()


@router.post("/api/sessions/{sid}/solver", summary="Choose the solver of the strokes (paper | multiscale)")
async def set_solver(state: AppDep, sid: str, body: SolverIn):
    """The strokes are re-solved with ``body.solver`` (:mod:`ibrush.solver.registry`); one undoable history
    state ``solver KIND``, saved with the session (and in its exported stroke file)."""
    def fn(s):
        def edit(doc: Document):
            doc.solver = body.solver
            if doc.strokes:
                s.solve(doc)
        s.apply(f"solver {body.solver}", edit)
        return {"solver": body.solver, "solve": s.last_solve}

    return await state.run(sid, fn)


@router.post("/api/sessions/{sid}/lighting/preset", summary="Start over from a lighting preset")
async def lighting_preset(state: AppDep, sid: str, body: PresetIn):
    L = await anyio.to_thread.run_sync(lambda: preset(body.name, body.count))

    def fn(s):
        def edit(doc: Document):
            doc.lighting = L.copy()
            doc.base_lighting = L.copy()
            doc.strokes = []
        s.apply(f"lighting preset {body.name}", edit)

    return await state.run(sid, fn)


@router.post("/api/sessions/{sid}/lighting/rotate", summary="Rotate the lighting (light sphere drag)")
async def lighting_rotate(state: AppDep, sid: str, body: RotateIn):
    R = rotation(body.matrix)

    def fn(s):
        base = s.gesture_base(body.gesture)

        def edit(doc: Document):
            doc.lighting = base.lighting.rotated(R)
            doc.held = True  # kept as it is, not re-solved (State.held)
            if base.base_lighting is not None:
                doc.base_lighting = base.base_lighting.rotated(R)
            if body.final:  # strokes take the colours they show now (Session.end_rotation's rule)
                doc.strokes = list(s.session.retarget(doc.strokes, doc.lighting))
        s.rotating = not body.final
        s.apply("rotate lighting", edit, body.gesture)

    return await state.run(sid, fn, throttle=True)


@router.post("/api/sessions/{sid}/lighting/envmap", summary="Start from an HDR environment map (EXR/HDR upload)")
async def lighting_envmap(state: AppDep, sid: str, file: UploadFile = File(...)):
    s = state.get(sid)
    if not s.ready:
        raise NotReady("the scene is still loading")
    data = await read_upload(file, MAX_ENVMAP_BYTES)
    name = Path(file.filename or "env.exr").name
    suffix = Path(name).suffix.lower()
    if suffix not in (".exr", ".hdr"):
        raise IbrushError(f"unsupported environment map type '{suffix}' (use .exr or .hdr)", field="file")

    def fitted():  # outside the lock, within the app's import_seconds (503, nothing changed, past them)
        with deadline(state.import_seconds, "importing the environment map"):
            return import_map(data, suffix, name, MAX_ENVMAP_PIXELS)
    env, info = await anyio.to_thread.run_sync(fitted)

    def fn(s):
        key = s.envs.add(env, {"name": Path(name).stem, "masked": False, "colours": ["#ffffff"]})

        def edit(doc: Document):
            L = env.lighting()
            L.name = Path(name).stem
            doc.lighting = L.copy()
            doc.base_lighting = L.copy()
            doc.strokes = []
            doc.env = EnvRef.make(key, env.scales)
        s.apply(f"environment map {name}", edit)
        load = info.get("load") or {}
        return {"fit": {k: info[k] for k in ("count", "fit_height", "seconds", "map_rel_rmse_256", "map_rel_rmse_resampled",
                                              "summary") if k in info},
                "lights": (info.get("split") or {}).get("lights", []),
                "warning": load.get("message") if load.get("shown") else None}

    return await state.run(sid, fn)


@router.post("/api/sessions/{sid}/lighting/mask", summary="Group the imported map's L-SRBFs by a mask (PNG upload)")
async def lighting_mask(state: AppDep, sid: str, file: UploadFile = File(...)):
    s = state.get(sid)
    if not s.ready:
        raise NotReady("the scene is still loading")
    if s.doc.env is None:
        raise IbrushError("import an environment map first (Env map…); a mask groups the imported map", field="file")
    data = await read_upload(file, MAX_BACKGROUND_BYTES)
    name = Path(file.filename or "mask.png").name
    env, _ = s.envs.get(s.doc.env)
    new, colours, info = await anyio.to_thread.run_sync(lambda: apply_mask(env, data, name, MAX_IMAGE_PIXELS))

    def fn(s):
        if s.doc.env is None:
            raise IbrushError("import an environment map first (Env map…)", field="file")
        old, meta = s.envs.get(s.doc.env)
        if old.base.centres.tobytes() != new.base.centres.tobytes():
            raise IbrushError("the imported map changed while the mask was read; upload it again", field="file")
        key = s.envs.add(new, {"name": meta.get("name"), "masked": True, "colours": colours, "mask_name": name})

        def edit(doc: Document):
            doc.env = EnvRef.make(key, new.scales)
            L = new.lighting()
            L.name = meta.get("name") or "imported"
            doc.lighting, doc.base_lighting = L.copy(), L.copy()
            if any(st.enabled and st.n_vertices for st in doc.strokes):
                s.solve(doc)
        s.apply(f"mask {name}", edit)
        return {"mask": info}

    return await state.run(sid, fn)


@router.get("/api/sessions/{sid}/lighting/groups.png", summary="The mask groups over the preview (RGBA PNG, 256 x 128)")
async def lighting_groups_png(state: AppDep, sid: str):
    s = ready(state, sid)
    if s.doc.env is None:
        raise NotFound("this session has no imported environment map")
    env, meta = s.envs.get(s.doc.env)
    data = await anyio.to_thread.run_sync(lambda: overlay_png(env, meta))
    return Response(data, media_type="image/png", headers={"Cache-Control": "max-age=3600"})


@router.post("/api/sessions/{sid}/lighting/keylight", summary="Key light: one sun from lit and shadow strokes")
async def lighting_keylight(state: AppDep, sid: str, body: KeyLightIn):
    """Search the sun's direction (ray-cast visibility over 10,242 directions, then refinement), its
    size (``fit_size``: from penumbra strokes; else ``radius_deg``), its power and the smooth lobes
    (:mod:`ibrush.solver.keylight`); ``lit`` / ``shadow``: explicit stroke ids (the page sends the strokes
    marked in its stroke list, the others by brightness). The sun becomes a fixed light and the lobes are
    solved around it by the session's solve, as after every later edit (so a toggle and its undo give this
    state back). The result is one undoable history state."""
    def fn(s):
        by_id = {st.id: st for st in s.doc.strokes}
        for i in body.lit + body.shadow:
            if i not in by_id:
                raise IbrushError(f"no stroke with id '{i}'", field="lit" if i in body.lit else "shadow")
        if set(body.lit) & set(body.shadow):
            raise IbrushError("a stroke cannot be both lit and shadow", field="shadow")
        ks = KeyLightSearch(s.loaded.scene, count=s.session.count)
        res = ks.solve(s.doc.strokes, lit=body.lit, shadow=body.shadow, radius=float(np.deg2rad(body.radius_deg)),
                       fit_radius=body.fit_size)
        ks.calibrate(res, s.session.solver, [by_id[i] for i in body.lit])

        def edit(doc: Document):  # the sun is fixed; the lobes are solved around it as every later edit does
            doc.lighting = res.lighting.copy()
            s.solve(doc)
        s.apply("key light", edit)
        return {"direction": res.direction.tolist(), "radiance": res.radiance.tolist(),
                "radius_deg": float(np.rad2deg(res.radius)), "radius_fitted": res.radius_fitted,
                "score": res.score, "residual": res.residual,
                "seconds": res.seconds}

    return await state.run(sid, fn)


@router.post("/api/sessions/{sid}/rotate", summary="Rotation tool: keep the radiance under the cursor (§4.4)")
async def rotate_tool(state: AppDep, sid: str, body: RotateToolIn):
    def fn(s):
        nf = len(s.loaded.scene.faces)
        for q in (body.grab, body.to):
            if q.face >= nf:
                raise IbrushError(f"face {q.face} is outside the mesh ({nf} triangles)", field="face")
            if abs(sum(q.bary) - 1.0) > 0.02:
                raise IbrushError("barycentric weights must sum to 1", field="bary")
        return s.rotation_step(body.gesture, (body.grab.face, body.grab.bary), (body.to.face, body.to.bary),
                               body.final)

    return await state.run(sid, fn, throttle=True)


def rotation(m) -> np.ndarray:
    """A request's 3x3 matrix as an exact rotation (the nearest orthonormal one, by SVD); an
    :class:`IbrushError` unless it is within 1e-3 of orthonormal with determinant > 0.99."""
    R = np.asarray(m, float)
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-3 or np.linalg.det(R) < 0.99:
        raise IbrushError("matrix must be a rotation (orthonormal, determinant 1)", field="matrix")
    u, _, vt = np.linalg.svd(R)
    return u @ vt
