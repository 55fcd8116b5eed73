"""Downloads: the env map as a lat-long EXR (Mitsuba convention) or tone-mapped PNG, the whole
Mitsuba scene as a zip, the strokes as an ``ibrush-strokes`` file, the session file. The files
are made by :mod:`ibrush.io.export`; an imported map exports its edited original."""
from __future__ import annotations

import json
from typing import Annotated

import anyio
from fastapi import APIRouter, Query
from fastapi.responses import Response

from ...camera import from_request as camera_from_request
from ...io.export import latlong_exr_bytes, latlong_png_bytes, mitsuba_zip_bytes
from ...io.images import exr_bytes
from ..state import WebSession
from .common import AppDep, attachment, ready, stem

router = APIRouter()


def imported_original(s: WebSession):
    """The imported map's edited original ``(H, W, 3)`` when it is what the session shows (grouped
    by a mask, or no stroke enabled), else ``None`` (the lobe sum is exported)."""
    if s.doc.env is None:
        return None
    env, meta = s.envs.get(s.doc.env)
    if meta.get("masked") or not any(st.enabled for st in s.doc.strokes):
        return env.edited_original()
    return None


@router.get("/api/sessions/{sid}/export/env.exr", summary="The env map as a lat-long EXR (Mitsuba convention)")
async def export_exr(state: AppDep, sid: str, height: Annotated[int, Query(ge=8, le=4096)] = 256):
    s = ready(state, sid)
    doc = s.doc
    original = imported_original(s)
    if original is not None:  # an imported map: the edited original at its own resolution
        data = await anyio.to_thread.run_sync(lambda: exr_bytes(original))
    else:
        data = await anyio.to_thread.run_sync(lambda: latlong_exr_bytes(doc.lighting, height))
    return Response(data, media_type="image/x-exr", headers=attachment(f"{stem(s)}_env.exr"))


@router.get("/api/sessions/{sid}/export/env.png", summary="The env map tone-mapped (current exposure) as PNG")
async def export_png(state: AppDep, sid: str, height: Annotated[int, Query(ge=8, le=4096)] = 256):
    s = ready(state, sid)
    data = await anyio.to_thread.run_sync(lambda: latlong_png_bytes(s.doc.lighting, s.doc.tonemap, height))
    return Response(data, media_type="image/png", headers=attachment(f"{stem(s)}_env.png"))


@router.get("/api/sessions/{sid}/export/mitsuba.zip", summary="The whole Mitsuba scene (XML, PLY, EXR) as a zip")
async def export_zip(state: AppDep, sid: str):
    s = ready(state, sid)

    def make():
        cam = camera_from_request(s.camera)
        base = s.loaded.scene.camera
        scene = s.loaded.scene.with_camera(cam.with_long_side(max(base.width, base.height)))
        return mitsuba_zip_bytes(scene, s.doc.lighting, s.doc.tonemap, stem(s), env_image=imported_original(s))

    data = await anyio.to_thread.run_sync(make)
    return Response(data, media_type="application/zip", headers=attachment(f"{stem(s)}_mitsuba.zip"))


@router.get("/api/sessions/{sid}/export/render.png", summary="The PRT image of the current view, tone-mapped (PNG)")
async def export_render(state: AppDep, sid: str):
    s = ready(state, sid)

    def make():
        import tempfile
        from pathlib import Path

        with tempfile.TemporaryDirectory() as d:  # the same file `ibrush solve SESSION` writes
            return s.session.write_render(Path(d) / "render.png").read_bytes()

    data = await anyio.to_thread.run_sync(make)
    return Response(data, media_type="image/png", headers=attachment(f"{stem(s)}_render.png"))


@router.get("/api/sessions/{sid}/export/strokes.json", summary="The strokes as an ibrush stroke file")
async def export_strokes(state: AppDep, sid: str):
    s = ready(state, sid)
    from ...strokes import strokes_to_dict

    d = strokes_to_dict(s.doc.strokes, s.loaded.scene, tonemap=s.doc.tonemap, solver=s.session.solver_settings())
    return Response(json.dumps(d, indent=1), media_type="application/json",
                    headers=attachment(f"{stem(s)}.strokes.json"))


@router.get("/api/sessions/{sid}/export/session.json", summary="The session file (document and history)")
async def export_session(state: AppDep, sid: str):
    s = state.get(sid)
    return Response(s.path.read_bytes(), media_type="application/json",
                    headers=attachment(f"{stem(s)}_session.json"))


@router.get("/api/sessions/{sid}/export/session.zip",
            summary="The session folder (session.json, its arrays, background, imported maps) as a zip")
async def export_session_zip(state: AppDep, sid: str):
    from ...io.export import folder_zip_bytes

    s = state.get(sid)
    async with state.lock(sid):  # no save in between: the JSON and the arrays it names travel together
        data = await anyio.to_thread.run_sync(
            lambda: folder_zip_bytes(s.folder, f"{stem(s)}_session",
                                     skip=lambda n: n.startswith(".") or ".unreadable-" in n))
    return Response(data, media_type="application/zip", headers=attachment(f"{stem(s)}_session.zip"))

