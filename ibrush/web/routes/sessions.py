"""Sessions (one per tab): create, list, open, the mesh, the view (camera), the tone map and
its region of interest, the colour picker's HDR value, undo / redo, and the session WebSocket
(radiance frames out, ``ping`` / ``dtype`` messages in; docs/web-app.md "Wire formats")."""
from __future__ import annotations

import json
import math
import time
from dataclasses import replace

import anyio
from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from fastapi.responses import Response

from ...core.errors import IbrushError
from ...geometry.camera import from_request as camera_from_request
from ...io.roi import region_log_average
from ..app import REQUEST_TAB, NotReady, to_json
from ..models import MAX_WS_MESSAGE, ColorIn, NewSessionIn, RoiIn, ToneIn, ViewIn
from ..state import Document, describe, preview_frame
from .common import AppDep, hdr

router = APIRouter()


@router.get("/api/sessions", summary="Recent sessions (most recent first)")
async def sessions_list(state: AppDep):
    return {"sessions": state.recent()}


@router.post("/api/sessions", summary="Create a session (one per tab) on a scene")
async def session_new(state: AppDep, body: NewSessionIn | None = None):
    s = state.create(body.scene if body else None)
    return s.public(state.catalog, state.loader)


@router.get("/api/sessions/{sid}", summary="The session's state")
async def session_get(state: AppDep, sid: str):
    s = state.get(sid)
    return s.public(state.catalog, state.loader) | {"clients": len(state.sockets.get(sid, ()))}


@router.get("/api/sessions/{sid}/mesh", summary="The mesh (binary, see docs/web-app.md)",
            description="Served as soon as the scene is read, before the session is ready (the page draws the "
                        "preview: the progress message's mesh_hash says when).")
async def mesh(state: AppDep, sid: str):
    s = state.get(sid)
    src = s.loaded or state.loader.preview(s.scene_id)  # the preview's has no BRDFs (docs/web-app.md)
    if src is None:
        raise NotReady("the scene is still loading")
    return Response(src.mesh_payload, media_type="application/octet-stream",
                    headers={"Cache-Control": "no-cache", "X-Mesh-Hash": src.scene.mesh_hash})


# ----------------------------------------------------------------------------- view and tone map
def _checked_camera(body) -> dict:
    """The request's page camera as a dict, validated (an :class:`IbrushError`, 400, if it is not one)."""
    cam = body.camera.model_dump()
    camera_from_request(cam)
    return cam


def _set_tonemap(s, label: str, gesture, **changes) -> dict:
    """The tone map with ``changes`` as one undoable step (one per ``gesture``); the page's answer."""
    def edit(doc: Document):
        doc.tonemap = replace(doc.tonemap, **changes)
    s.apply(label, edit, gesture)
    return {"tonemap": s.doc.tonemap.to_dict()}


@router.put("/api/sessions/{sid}/camera", summary="The camera stopped: rebuild the view transfer and stream")
async def camera(state: AppDep, sid: str, body: ViewIn):
    cam = _checked_camera(body)

    def fn(s):
        s.set_camera(cam)
        t0 = time.perf_counter()
        s.ensure_view()
        return {"view_seconds": round(time.perf_counter() - t0, 4)}

    return await state.run(sid, fn, tag=body.tag, fresh=True)


@router.put("/api/sessions/{sid}/tonemap", summary="Set the key value / exposure / saturation")
async def tonemap(state: AppDep, sid: str, body: ToneIn):
    changes = {k: v for k, v in body.model_dump().items() if k != "gesture" and v is not None}
    return await state.run(sid, lambda s: _set_tonemap(s, "exposure", body.gesture, **changes), push=False)


@router.post("/api/sessions/{sid}/tonemap/roi", summary="Set the exposure from a rubber-band region (§3.3)")
async def roi(state: AppDep, sid: str, body: RoiIn):
    cam = _checked_camera(body)

    def fn(s):
        before = s.camera
        s.set_camera(cam)
        try:
            lw = region_log_average(s.loaded.scene, camera_from_request(s.camera), s.radiance(), body.rect,
                                    s.doc.tonemap.delta)
        except IbrushError:  # refused: the session keeps its camera
            s.set_camera(before)
            raise
        return _set_tonemap(s, "exposure from region", body.gesture, log_average=lw)

    return await state.run(sid, fn, push=True, fresh=True)


@router.post("/api/sessions/{sid}/color", summary="A picked sRGB color as HDR under the current tone map")
async def color(state: AppDep, sid: str, body: ColorIn):
    s = state.get(sid)
    if not s.ready:
        raise NotReady("the scene is still loading")
    return {"hdr": hdr(s, body).tolist()}


# ----------------------------------------------------------------------------- history
async def _history_step(state, sid: str, key: str, step) -> dict:
    """Undo or redo (one history per session, whichever tab made the entry); the reply and every
    socket of the session name what it was, its stroke, the tab that made it and the tab that undid it."""
    tab = REQUEST_TAB.get()
    label = await state.run(sid, step)
    out = {key: label, **describe(label), "by": tab}
    await state.broadcast_json(sid, {"type": "history", **out})
    return out


@router.post("/api/sessions/{sid}/undo", summary="Undo the session's last action (whichever tab made it)",
             description="The reply names the entry undone: its label, action, stroke id and the tab that "
                         "made it (the X-Ibrush-Tab header of its request); the session's sockets get the same "
                         "as a 'history' message.")
async def undo(state: AppDep, sid: str):
    return await _history_step(state, sid, "undone", lambda s: s.undo())


@router.post("/api/sessions/{sid}/redo", summary="Redo the session's last undone action",
             description="The reply names the entry redone, as for undo.")
async def redo(state: AppDep, sid: str):
    return await _history_step(state, sid, "redone", lambda s: s.redo())


# ----------------------------------------------------------------------------- websocket
@router.websocket("/api/sessions/{sid}/ws")
async def ws_endpoint(ws: WebSocket, sid: str, dtype: str = "f32"):
    state = ws.app.state.ibrush
    try:
        s = state.get(sid)
    except IbrushError as exc:
        await ws.accept()
        await ws.send_text(to_json({"type": "error", "error": str(exc)}))
        await ws.close(code=4404)
        return
    await ws.accept()
    ws.ibrush_dtype = dtype if dtype in ("f32", "f16") else "f32"
    state.sockets.setdefault(sid, set()).add(ws)
    try:
        await ws.send_text(to_json({"type": "state", "state": s.public(state.catalog, state.loader)}))
        if s.ready:
            async with state.lock(sid):
                frame = await anyio.to_thread.run_sync(lambda: s.frame(ws.ibrush_dtype, 0, True))
            await ws.send_bytes(frame)
        else:
            state.start_loading(s)
            pv = state.loader.preview(s.scene_id)
            if pv is not None:  # the shaded model while the session gets ready (the loader sends it to later sockets)
                await ws.send_bytes(preview_frame(pv, ws.ibrush_dtype))
        while True:
            msg = await ws.receive()
            if msg["type"] == "websocket.disconnect":
                break
            reply = handle_ws_message(ws, msg)
            if reply is not None:
                await ws.send_text(to_json(reply))
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        state.sockets.get(sid, set()).discard(ws)


class _NonFinite(ValueError):
    pass


def _no_constant(name):
    raise _NonFinite(name)


def handle_ws_message(ws, msg) -> dict | None:
    """Validate and answer one message from the page (JSON text, at most 4 KiB)."""
    if msg.get("bytes") is not None:
        return {"type": "error", "error": "binary messages are not accepted from the page"}
    text = msg.get("text") or ""
    if len(text) > MAX_WS_MESSAGE:
        return {"type": "error", "error": f"message too large (limit {MAX_WS_MESSAGE} bytes)"}
    try:
        m = json.loads(text, parse_constant=_no_constant)
    except _NonFinite:
        return {"type": "error", "error": "numbers must be finite (NaN and Infinity are not JSON)"}
    except RecursionError:
        return {"type": "error", "error": "message nested too deeply"}
    except ValueError:  # json.JSONDecodeError
        return {"type": "error", "error": "messages must be JSON"}
    if not isinstance(m, dict) or not isinstance(m.get("type"), str):
        return {"type": "error", "error": "messages must be objects with a string 'type'"}
    if m["type"] == "ping":
        t = m.get("t")
        ok = (isinstance(t, int) and not isinstance(t, bool)) or (isinstance(t, float) and math.isfinite(t))
        return {"type": "pong", "t": t if ok else None}
    if m["type"] == "dtype":
        if m.get("value") not in ("f32", "f16"):
            return {"type": "error", "error": "dtype must be 'f32' or 'f16'"}
        ws.ibrush_dtype = m["value"]
        return {"type": "dtype", "value": ws.ibrush_dtype}
    return {"type": "error", "error": f"unknown message type {m['type'][:40]!r}"}
