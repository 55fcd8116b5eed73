"""What the routers share: the server state as a FastAPI dependency, the ready-session check,
upload reading, download headers, and the page's colour as HDR."""
from __future__ import annotations

import re
from typing import Annotated

import numpy as np
from fastapi import Depends, UploadFile
from fastapi.responses import JSONResponse
from starlette.requests import HTTPConnection

from ...core.errors import IbrushError
from ...core.tonemap import paint_color_to_hdr
from ..app import REQUEST_TAB, TAB_ID, App, NotFound, NotReady
from ..state import WebSession


async def current_app(conn: HTTPConnection) -> App:
    """The :class:`App` of the application serving this request or WebSocket; notes the tab it
    comes from (an ``X-Ibrush-Tab`` header the page sends, :data:`~ibrush.web.app.REQUEST_TAB`)."""
    tab = conn.headers.get("x-ibrush-tab")
    REQUEST_TAB.set(tab if tab and TAB_ID.match(tab) else None)
    return conn.app.state.ibrush


#: a route parameter that receives the server state
AppDep = Annotated[App, Depends(current_app)]


def err(status: int, message: str) -> JSONResponse:
    return JSONResponse({"error": message}, status_code=status)


def ready(state: App, sid: str) -> WebSession:
    """The session ``sid`` once its scene is loaded (409 before)."""
    s = state.get(sid)
    if not s.ready:
        raise NotReady("the scene is still loading")
    return s


def stem(s: WebSession) -> str:
    """A file-name stem for downloads: the scene's name, reduced to ``[A-Za-z0-9_-]``, at most 40."""
    name = s.loaded.scene.name if s.loaded is not None else "ibrush"
    return re.sub(r"[^A-Za-z0-9_-]+", "_", name)[:40] or "ibrush"


def attachment(name: str) -> dict:
    return {"Content-Disposition": f'attachment; filename="{name}"', "Cache-Control": "no-store"}


async def read_upload(file: UploadFile, limit: int) -> bytes:
    data = await file.read(limit + 1)
    if len(data) > limit:
        raise IbrushError(f"file too large (limit {limit // (1024 * 1024)} MB)", field="file")
    if not data:
        raise IbrushError("the uploaded file is empty", field="file")
    return data


def hdr(s: WebSession, c) -> np.ndarray:
    """A :class:`~ibrush.web.models.ColorIn` (picked sRGB + exposure stops) as linear HDR RGB
    under the session's tone map, by the paint rule (:func:`ibrush.core.tonemap.paint_color_to_hdr`:
    white and near-white ask for at most 16 x the tone map's mid level x 2^EV)."""
    try:
        return paint_color_to_hdr(s.doc.tonemap, np.array(c.srgb, float), c.intensity)
    except ValueError as exc:
        raise IbrushError(str(exc), field="color") from None


def find_stroke(doc, stroke_id: str) -> int:
    for i, st in enumerate(doc.strokes):
        if st.id == stroke_id:
            return i
    raise NotFound(f"no stroke '{stroke_id}' in this session")
