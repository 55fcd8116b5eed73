"""The web app's HTTP and WebSocket API (FastAPI) and its static front end.

``create_app(...)`` builds the application; ``ibrush serve`` runs it on uvicorn bound to
127.0.0.1. Every request body is a validated pydantic model (types, sizes, ranges; the OpenAPI
schema at ``/openapi.json`` describes them all); request bodies are capped in size by
:class:`BodyLimit`; scenes are opened only by catalog id (:mod:`ibrush.web.catalog`).

Errors come back as ``{"error": "<one clear sentence>"}`` with status 400 (bad input, the
session is unchanged), 404 (no such session / stroke), 409 (not ready yet), 413 (too large) or
422 (a malformed request, with the offending field named).
"""
from __future__ import annotations

import asyncio
import hashlib
import io
import json
import re
import tempfile
import time
import zipfile
from pathlib import Path
from typing import Annotated, Literal

import anyio
import numpy as np
from fastapi import FastAPI, File, Query, Request, UploadFile, WebSocket, WebSocketDisconnect
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, PlainTextResponse, Response
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException

from ..errors import IbrushError
from . import brushes
from .catalog import SceneCatalog
from .runtime import SceneLoader
from .state import Document, WebSession, camera_from_request, check_session_id, new_session_id

WEB_DIR = Path(__file__).resolve().parent
STATIC_DIR = WEB_DIR / "static"
NODE_DIR = WEB_DIR / "node_modules"

#: front-end files served from node_modules (exactly these; nothing else there is reachable)
VENDOR_FILES = {
    "three/three.module.js": "three/build/three.module.js",
    "three/three.core.js": "three/build/three.core.js",
    "three/addons/controls/OrbitControls.js": "three/examples/jsm/controls/OrbitControls.js",
    "three/addons/lines/LineSegments2.js": "three/examples/jsm/lines/LineSegments2.js",
    "three/addons/lines/LineSegmentsGeometry.js": "three/examples/jsm/lines/LineSegmentsGeometry.js",
    "three/addons/lines/LineMaterial.js": "three/examples/jsm/lines/LineMaterial.js",
    "three/addons/lines/Line2.js": "three/examples/jsm/lines/Line2.js",
    "three/addons/lines/LineGeometry.js": "three/examples/jsm/lines/LineGeometry.js",
    "three-mesh-bvh/index.module.js": "three-mesh-bvh/build/index.module.js",
}

MAX_JSON_BODY = 2 * 1024 * 1024
MAX_BACKGROUND_BYTES = 16 * 1024 * 1024
MAX_ENVMAP_BYTES = 64 * 1024 * 1024
MAX_IMAGE_PIXELS = 40_000_000
MAX_WS_MESSAGE = 4096
MAX_SESSIONS_IN_MEMORY = 64

# ----------------------------------------------------------------------------- request models
Finite = Annotated[float, Field(allow_inf_nan=False, ge=-1e6, le=1e6)]
Vec3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]
Gesture = Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,48}$")]
Unit = Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=1.0)]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class CameraIn(Strict):
    """The page's camera: three.js-style vertical field of view in degrees, canvas pixels."""

    origin: Vec3
    target: Vec3
    up: Vec3
    fov: Annotated[float, Field(allow_inf_nan=False, ge=1.0, le=170.0)]
    width: Annotated[int, Field(ge=8, le=8192)]
    height: Annotated[int, Field(ge=8, le=8192)]


class NewSessionIn(Strict):
    scene: Annotated[str, Field(min_length=1, max_length=512)] | None = None


class ViewIn(Strict):
    camera: CameraIn
    tag: Annotated[int, Field(ge=0, lt=2**32)] = 0


class ToneIn(Strict):
    key: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=100.0)] | None = None
    log_average: Annotated[float, Field(allow_inf_nan=False, ge=1e-9, le=1e9)] | None = None
    saturation: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=1.0)] | None = None
    gesture: Gesture | None = None


class RoiIn(Strict):
    camera: CameraIn
    rect: Annotated[list[Annotated[float, Field(allow_inf_nan=False, ge=-1e5, le=1e5)]],
                    Field(min_length=4, max_length=4)]
    gesture: Gesture | None = None


class ColorIn(Strict):
    srgb: Annotated[list[Unit], Field(min_length=3, max_length=3)]
    intensity: Annotated[float, Field(allow_inf_nan=False, ge=-12.0, le=12.0)] = 0.0


class PresetIn(Strict):
    name: Literal["warm_key_cool_fill", "sky", "studio", "constant"]
    count: Literal[162, 642] = 162


class RotateIn(Strict):
    """A rotation of the lighting, relative to the lighting at the start of the gesture."""

    matrix: Annotated[list[Annotated[list[Annotated[float, Field(allow_inf_nan=False, ge=-1.01, le=1.01)]],
                                     Field(min_length=3, max_length=3)]], Field(min_length=3, max_length=3)]
    gesture: Gesture | None = None
    final: bool = Field(True, description="the last step of the drag: re-target the strokes")


class PointIn(Strict):
    """A surface point the page ray cast: world position, optional normal and canvas pixel."""

    p: Vec3
    n: Vec3 | None = None
    xy: Annotated[list[Annotated[float, Field(allow_inf_nan=False, ge=-1e5, le=1e5)]],
                  Field(min_length=2, max_length=2)] | None = None


Points = Annotated[list[PointIn], Field(min_length=1, max_length=2000)]
StrokeId = Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,40}$")]


class StrokeIn(Strict):
    brush: Literal["diffuse", "specular"]
    color: ColorIn
    radius: Annotated[float, Field(allow_inf_nan=False, ge=0.5, le=1000.0, description="brush radius, canvas pixels")]
    points: Points
    camera: CameraIn
    gesture: Gesture | None = None


class StrokePointsIn(Strict):
    points: Points
    gesture: Gesture | None = None


class StrokePatchIn(Strict):
    color: ColorIn | None = None
    enabled: bool | None = None
    brush: Literal["diffuse", "specular"] | None = None
    gesture: Gesture | None = None


class StrokeMoveIn(Strict):
    grab: Vec3
    to: Vec3
    camera: CameraIn
    gesture: Gesture | None = None


class SurfacePointIn(Strict):
    """A point inside a triangle: face index and barycentric weights of its three vertices."""

    face: Annotated[int, Field(ge=0, lt=2**31)]
    bary: Annotated[list[Annotated[float, Field(allow_inf_nan=False, ge=-0.01, le=1.01)]],
                    Field(min_length=3, max_length=3)]


class RotateToolIn(Strict):
    grab: SurfacePointIn
    to: SurfacePointIn
    gesture: Gesture
    final: bool = Field(False, description="the last step of the drag: re-target the strokes")


MAX_STROKE_POINTS = 20000
MAX_STROKES = 500


# ----------------------------------------------------------------------------- helpers
class BodyLimit:
    """ASGI middleware: refuse request bodies over a size (by Content-Length and by counting)."""

    def __init__(self, app, default: int = MAX_JSON_BODY, limits: dict | None = None):
        self.app = app
        self.default = default
        self.limits = limits or {}

    def limit_for(self, path: str) -> int:
        for suffix, n in self.limits.items():
            if path.endswith(suffix):
                return n
        return self.default

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        limit = self.limit_for(scope.get("path", ""))
        for k, v in scope.get("headers", []):
            if k == b"content-length":
                try:
                    n = int(v)
                except ValueError:
                    n = limit + 1
                if n > limit:
                    return await _too_large(send, limit)
        seen = 0

        async def limited():
            nonlocal seen
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > limit:
                    raise _TooLarge()
            return msg

        try:
            await self.app(scope, limited, send)
        except _TooLarge:
            await _too_large(send, limit)


class _TooLarge(Exception):
    pass


async def _too_large(send, limit):
    body = json.dumps({"error": f"request body too large (limit {limit // (1024 * 1024)} MB)"}).encode()
    await send({"type": "http.response.start", "status": 413,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})


def _err(status: int, message: str) -> JSONResponse:
    return JSONResponse({"error": message}, status_code=status)


class NotFound(IbrushError):
    pass


class NotReady(IbrushError):
    pass


# ----------------------------------------------------------------------------- the app
class App:
    """Server state: the catalog, the scene loader, the sessions and their sockets."""

    def __init__(self, catalog: SceneCatalog, session_root: Path, default_scene: str | None = None):
        self.catalog = catalog
        self.root = Path(session_root).expanduser()
        self.root.mkdir(parents=True, exist_ok=True)
        self.default_scene = default_scene or catalog.default_id()
        self.loader = SceneLoader()
        self.sessions: dict[str, WebSession] = {}
        self.locks: dict[str, asyncio.Lock] = {}
        self.sockets: dict[str, set] = {}
        self.waiters: dict[str, asyncio.Task] = {}
        self.state_sent: dict[str, float] = {}
        self.state_pending: set = set()

    # ---------------------------------------------------------------- sessions
    def lock(self, sid: str) -> asyncio.Lock:
        if sid not in self.locks:
            self.locks[sid] = asyncio.Lock()
        return self.locks[sid]

    def create(self, scene_id: str | None) -> WebSession:
        entry = self.catalog.get(scene_id or self.default_scene)
        sid = new_session_id()
        s = WebSession(sid, self.root / sid, entry.id)
        s.save()
        self.sessions[sid] = s
        self._evict()
        self.start_loading(s)
        return s

    def get(self, sid: str) -> WebSession:
        try:
            check_session_id(sid)
        except IbrushError:
            raise NotFound("no such session (malformed id)") from None
        s = self.sessions.get(sid)
        if s is None:
            folder = self.root / sid
            if not (folder / "session.json").exists():
                raise NotFound("no such session (it may have been deleted)")
            s = WebSession.load(folder)
            self.sessions[sid] = s
            self._evict()
            self.start_loading(s)
        return s

    def _evict(self):
        while len(self.sessions) > MAX_SESSIONS_IN_MEMORY:
            for sid in list(self.sessions):
                if not self.sockets.get(sid):
                    del self.sessions[sid]
                    break
            else:
                break

    def recent(self, limit: int = 20) -> list[dict]:
        out = []
        for f in self.root.glob("*/session.json"):
            try:
                d = json.loads(f.read_text())
                out.append({"id": d["id"], "scene_id": d["scene_id"], "updated": d.get("updated", 0),
                            "strokes": len((d.get("document") or {}).get("strokes", [])),
                            "clients": len(self.sockets.get(d["id"], ()))})
            except (OSError, ValueError, KeyError, TypeError):
                continue
        out.sort(key=lambda r: -r["updated"])
        return out[:limit]

    # ---------------------------------------------------------------- scene loading
    def start_loading(self, s: WebSession) -> None:
        try:
            entry = self.catalog.get(s.scene_id)
        except IbrushError as exc:
            s.warnings.append(str(exc))
            return
        self.loader.start(entry)
        if s.id not in self.waiters or self.waiters[s.id].done():
            try:
                loop = asyncio.get_running_loop()
            except RuntimeError:
                return
            self.waiters[s.id] = loop.create_task(self._wait_loaded(s))

    async def _wait_loaded(self, s: WebSession) -> None:
        last = None
        while True:
            p = self.loader.progress(s.scene_id)
            if p is None:
                return
            pub = p.public()
            if pub != last:
                await self.broadcast_json(s.id, {"type": "progress", **pub})
                last = pub
            if p.error:
                return
            if p.done:
                break
            await asyncio.sleep(0.1)
        loaded = self.loader.get(s.scene_id)
        async with self.lock(s.id):
            if not s.attached:
                def attach():
                    s.loaded = loaded
                    s.restore_documents()
                    s.attach(loaded)
                try:
                    await anyio.to_thread.run_sync(attach)
                except IbrushError as exc:
                    s.loaded = None
                    s.attached = False
                    s.warnings.append(str(exc))
                    await self.broadcast_json(s.id, {"type": "error", "error": str(exc)})
                    return
        await self.broadcast_state(s)
        await self.push(s, fresh=True)

    # ---------------------------------------------------------------- sockets
    async def broadcast_json(self, sid: str, msg: dict) -> None:
        text = json.dumps(msg)
        for ws in list(self.sockets.get(sid, ())):
            try:
                await ws.send_text(text)
            except Exception:
                self.sockets.get(sid, set()).discard(ws)

    async def broadcast_state(self, s: WebSession, throttle: bool = False) -> None:
        """Send the session's state to its sockets; with ``throttle`` (during a drag) at most
        every 0.25 s, the last one always sent."""
        if not self.sockets.get(s.id):
            return
        now = time.monotonic()
        last = self.state_sent.get(s.id, 0.0)
        if throttle and now - last < 0.25:
            if s.id not in self.state_pending:
                async def later():
                    await asyncio.sleep(0.25 - (time.monotonic() - self.state_sent.get(s.id, 0.0)))
                    self.state_pending.discard(s.id)
                    await self.broadcast_state(s)
                self.state_pending.add(s.id)
                asyncio.get_running_loop().create_task(later())
            return
        self.state_sent[s.id] = now
        await self.broadcast_json(s.id, {"type": "state", "state": s.public(self.catalog, self.loader)})

    async def push(self, s: WebSession, tag: int = 0, fresh: bool = False) -> None:
        """Send the current radiance frame to every socket of the session."""
        socks = list(self.sockets.get(s.id, ()))
        if not socks or not s.ready:
            return
        frames = {}
        for ws in socks:
            dt = getattr(ws, "ibrush_dtype", "f32")
            if dt not in frames:
                frames[dt] = await anyio.to_thread.run_sync(lambda: s.frame(dt, tag, fresh))
            try:
                await ws.send_bytes(frames[dt])
            except Exception:
                self.sockets.get(s.id, set()).discard(ws)

    # ---------------------------------------------------------------- running actions
    async def run(self, sid: str, fn, *, push: bool = True, tag: int = 0, fresh: bool = False, ready=True,
                  throttle: bool = False):
        """Run ``fn(session)`` in a worker thread under the session's lock; then broadcast
        (the radiance frame, then the state; ``throttle`` for the steps of a drag)."""
        s = self.get(sid)
        if ready and not s.ready:
            raise NotReady("the scene is still loading; wait for the progress bar to finish")
        async with self.lock(sid):
            result = await anyio.to_thread.run_sync(lambda: fn(s))
            if push:
                await self.push(s, tag=tag, fresh=fresh)
        await self.broadcast_state(s, throttle=throttle)
        return result


def create_app(catalog: SceneCatalog | None = None, session_root=None, default_scene: str | None = None) -> FastAPI:
    """The FastAPI application (see the module docstring and docs/web-app.md)."""
    from ..commands.serve import default_session_root

    catalog = catalog or SceneCatalog()
    session_root = session_root or default_session_root()
    state = App(catalog, Path(session_root), default_scene)
    api = FastAPI(title="ibrush", version="1", description="The Illumination Brush web app: paint on a model, "
                  "get the environment lighting. Binary radiance frames stream over the session WebSocket.",
                  docs_url=None, redoc_url=None)  # their pages load from a CDN; /openapi.json stays
    api.state.ibrush = state
    api.add_middleware(BodyLimit, default=MAX_JSON_BODY,
                       limits={"/background": MAX_BACKGROUND_BYTES + 65536, "/lighting/envmap": MAX_ENVMAP_BYTES + 65536,
                               "/lighting/mask": MAX_BACKGROUND_BYTES + 65536})

    # ---------------------------------------------------------------- errors
    @api.exception_handler(NotFound)
    async def _nf(request, exc):
        return _err(404, str(exc))

    @api.exception_handler(NotReady)
    async def _nr(request, exc):
        return _err(409, str(exc))

    @api.exception_handler(IbrushError)
    async def _ib(request, exc):
        return _err(400, str(exc))

    @api.exception_handler(RequestValidationError)
    async def _val(request, exc):
        parts = []
        for e in exc.errors()[:5]:
            loc = ".".join(str(x) for x in e.get("loc", ()) if x != "body")
            parts.append(f"{loc or 'body'}: {e.get('msg')}")
        return JSONResponse({"error": "invalid request: " + "; ".join(parts)}, status_code=422)

    @api.exception_handler(StarletteHTTPException)
    async def _http(request, exc):
        return _err(exc.status_code, str(exc.detail))

    @api.exception_handler(Exception)
    async def _any(request, exc):
        return _err(500, f"internal error ({type(exc).__name__}: {exc}); the session was left as it was")

    # ---------------------------------------------------------------- static files
    @api.get("/", include_in_schema=False)
    async def index():
        return FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-cache"})

    api.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

    @api.get("/vendor/{path:path}", include_in_schema=False)
    async def vendor(path: str):
        rel = VENDOR_FILES.get(path)
        if rel is None:
            return _err(404, "not a served front-end file")
        f = NODE_DIR / rel
        if not f.exists():
            return _err(503, f"{rel} is not installed: run `make setup` (npm ci in ibrush/web)")
        return FileResponse(f, media_type="text/javascript", headers={"Cache-Control": "max-age=3600"})

    @api.get("/gen/tonemap.js", include_in_schema=False)
    async def tonemap_js():
        from ..tonemap import DEFAULT_MAX_DISPLAY, GLSL_TONEMAP, LUMINANCE_WEIGHTS

        body = (f"// generated from ibrush/tonemap.py\nexport const GLSL_TONEMAP = {json.dumps(GLSL_TONEMAP)};\n"
                f"export const LUMINANCE = {json.dumps(LUMINANCE_WEIGHTS.tolist())};\n"
                f"export const MAX_DISPLAY = {DEFAULT_MAX_DISPLAY};\n")
        return Response(body, media_type="text/javascript", headers={"Cache-Control": "no-cache"})

    # ---------------------------------------------------------------- catalog and sessions
    @api.get("/api/info", summary="Server limits and capabilities")
    async def info():
        from ..lighting import preset_names

        return {"brushes": brushes.available(), "presets": preset_names(), "default_scene": state.default_scene,
                "limits": {"json_body": MAX_JSON_BODY, "background_bytes": MAX_BACKGROUND_BYTES,
                           "envmap_bytes": MAX_ENVMAP_BYTES}}

    @api.get("/api/scenes", summary="Scenes that can be opened")
    async def scenes():
        return {"scenes": [e.public() for e in catalog.entries()], "default": state.default_scene}

    @api.get("/api/sessions", summary="Recent sessions (most recent first)")
    async def sessions_list():
        return {"sessions": state.recent()}

    @api.post("/api/sessions", summary="Create a session (one per tab) on a scene")
    async def session_new(body: NewSessionIn | None = None):
        s = state.create(body.scene if body else None)
        return s.public(catalog, state.loader)

    @api.get("/api/sessions/{sid}", summary="The session's state")
    async def session_get(sid: str):
        s = state.get(sid)
        return s.public(catalog, state.loader) | {"clients": len(state.sockets.get(sid, ()))}

    @api.get("/api/sessions/{sid}/mesh", summary="The mesh (binary, see docs/web-app.md)")
    async def mesh(sid: str):
        s = state.get(sid)
        if s.loaded is None:
            raise NotReady("the scene is still loading")
        return Response(s.loaded.mesh_payload, media_type="application/octet-stream",
                        headers={"Cache-Control": "no-cache", "X-Mesh-Hash": s.loaded.scene.mesh_hash})

    # ---------------------------------------------------------------- view and tone map
    @api.put("/api/sessions/{sid}/camera", summary="The camera stopped: rebuild the view transfer and stream")
    async def camera(sid: str, body: ViewIn):
        cam = body.camera.model_dump()
        camera_from_request(cam)

        def fn(s):
            s.set_camera(cam)
            t0 = time.perf_counter()
            s.ensure_view()
            return {"view_seconds": round(time.perf_counter() - t0, 4)}

        return await state.run(sid, fn, tag=body.tag, fresh=True)

    @api.put("/api/sessions/{sid}/tonemap", summary="Set the key value / exposure / saturation")
    async def tonemap(sid: str, body: ToneIn):
        from dataclasses import replace

        changes = {k: v for k, v in body.model_dump().items() if k != "gesture" and v is not None}

        def fn(s):
            def edit(doc: Document):
                doc.tonemap = replace(doc.tonemap, **changes)
            s.apply("exposure", edit, body.gesture)
            return {"tonemap": s.doc.tonemap.to_dict()}

        return await state.run(sid, fn, push=False)

    @api.post("/api/sessions/{sid}/tonemap/roi", summary="Set the exposure from a rubber-band region (§3.3)")
    async def roi(sid: str, body: RoiIn):
        cam = body.camera.model_dump()
        camera_from_request(cam)

        def fn(s):
            from dataclasses import replace

            s.set_camera(cam)
            lw = roi_log_average(s, body.rect)

            def edit(doc: Document):
                doc.tonemap = replace(doc.tonemap, log_average=lw)
            s.apply("exposure from region", edit, body.gesture)
            return {"tonemap": s.doc.tonemap.to_dict()}

        return await state.run(sid, fn, push=True, fresh=True)

    @api.post("/api/sessions/{sid}/color", summary="A picked sRGB color as HDR under the current tone map")
    async def color(sid: str, body: ColorIn):
        from ..tonemap import display_to_hdr_color

        s = state.get(sid)
        if not s.ready:
            raise NotReady("the scene is still loading")
        hdr = display_to_hdr_color(s.doc.tonemap, np.array(body.srgb, float)) * 2.0 ** body.intensity
        return {"hdr": hdr.tolist()}

    # ---------------------------------------------------------------- lighting
    @api.get("/api/sessions/{sid}/lighting", summary="The current lighting (ibrush-lighting JSON)")
    async def lighting(sid: str):
        s = state.get(sid)
        if not s.ready:
            raise NotReady("the scene is still loading")
        return s.doc.lighting.to_dict()

    @api.post("/api/sessions/{sid}/lighting/preset", summary="Start over from a lighting preset")
    async def lighting_preset(sid: str, body: PresetIn):
        from ..lighting import preset

        L = await anyio.to_thread.run_sync(lambda: preset(body.name, body.count))

        def fn(s):
            def edit(doc: Document):
                doc.lighting = L.copy()
                doc.base_lighting = L.copy()
                doc.strokes = []
            s.apply(f"lighting preset {body.name}", edit)

        return await state.run(sid, fn)

    @api.post("/api/sessions/{sid}/lighting/rotate", summary="Rotate the lighting (light sphere drag)")
    async def lighting_rotate(sid: str, body: RotateIn):
        R = _rotation(body.matrix)

        def fn(s):
            base = s.gesture_base(body.gesture)

            def edit(doc: Document):
                doc.lighting = base.lighting.rotated(R)
                if base.base_lighting is not None:
                    doc.base_lighting = base.base_lighting.rotated(R)
                if body.final:
                    _retarget(s, doc)
            s.rotating = not body.final
            s.apply("rotate lighting", edit, body.gesture)

        return await state.run(sid, fn, throttle=True)

    @api.post("/api/sessions/{sid}/lighting/envmap", summary="Start from an HDR environment map (EXR/HDR upload)")
    async def lighting_envmap(sid: str, file: UploadFile = File(...)):
        s = state.get(sid)
        if not s.ready:
            raise NotReady("the scene is still loading")
        data = await _read_upload(file, MAX_ENVMAP_BYTES)
        name = Path(file.filename or "env.exr").name
        suffix = Path(name).suffix.lower()
        if suffix not in (".exr", ".hdr"):
            raise IbrushError(f"unsupported environment map type '{suffix}' (use .exr or .hdr)", field="file")
        from .envedit import import_map

        env, info = await anyio.to_thread.run_sync(lambda: import_map(data, suffix, name, MAX_IMAGE_PIXELS))

        def fn(s):
            key = s.envs.add(env, {"name": Path(name).stem, "masked": False, "colours": ["#ffffff"]})

            def edit(doc: Document):
                from .envedit import EnvRef

                L = env.lighting()
                L.name = Path(name).stem
                doc.lighting = L.copy()
                doc.base_lighting = L.copy()
                doc.strokes = []
                doc.env = EnvRef.make(key, env.scales)
            s.apply(f"environment map {name}", edit)
            return {"fit": {k: info[k] for k in ("count", "fit_height", "seconds", "map_rel_rmse_256") if k in info}}

        return await state.run(sid, fn)

    @api.post("/api/sessions/{sid}/lighting/mask", summary="Group the imported map's L-SRBFs by a mask (PNG upload)")
    async def lighting_mask(sid: str, file: UploadFile = File(...)):
        from .envedit import EnvRef, apply_mask

        s = state.get(sid)
        if not s.ready:
            raise NotReady("the scene is still loading")
        if s.doc.env is None:
            raise IbrushError("import an environment map first (Env map…); a mask groups the imported map", field="file")
        data = await _read_upload(file, MAX_BACKGROUND_BYTES)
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

    @api.get("/api/sessions/{sid}/lighting/groups.png", summary="The mask groups over the preview (RGBA PNG, 256 x 128)")
    async def lighting_groups_png(sid: str):
        from .envedit import overlay_png

        s = _ready(state, sid)
        if s.doc.env is None:
            raise NotFound("this session has no imported environment map")
        env, meta = s.envs.get(s.doc.env)
        data = await anyio.to_thread.run_sync(lambda: overlay_png(env, meta))
        return Response(data, media_type="image/png", headers={"Cache-Control": "max-age=3600"})

    # ---------------------------------------------------------------- strokes (§3.1, §3.2, §4.3)
    def _hdr(s, c: ColorIn) -> np.ndarray:
        from ..tonemap import display_to_hdr_color

        return display_to_hdr_color(s.doc.tonemap, np.array(c.srgb, float)) * 2.0 ** c.intensity

    def _find(doc: Document, stroke_id: str) -> int:
        for i, st in enumerate(doc.strokes):
            if st.id == stroke_id:
                return i
        raise NotFound(f"no stroke '{stroke_id}' in this session")

    def _need_brushes():
        if not brushes.available():
            raise IbrushError("this ibrush has no stroke solver (ibrush.strokes / ibrush.solve)")

    @api.post("/api/sessions/{sid}/strokes", summary="Paint a new stroke (the lighting is re-solved)")
    async def stroke_new(sid: str, body: StrokeIn):
        _need_brushes()
        cam = body.camera.model_dump()
        camera = camera_from_request(cam)

        def fn(s):
            if len(s.doc.strokes) >= MAX_STROKES:
                raise IbrushError(f"a session holds at most {MAX_STROKES} strokes", field="strokes")
            hdr = _hdr(s, body.color)
            s.stroke_counter += 1
            sid_ = str(s.stroke_counter)
            pts = np.array([q.p for q in body.points])
            xy = [q.xy for q in body.points] if all(q.xy is not None for q in body.points) else None
            st = brushes.new_stroke(s.loaded.scene, sid_, body.brush, hdr, body.radius, pts, camera, xy)
            s.set_camera(cam, save=False)

            def edit(doc: Document):
                doc.strokes.append(st)
                s.solve(doc)
            s.apply(f"paint {body.brush} stroke", edit, body.gesture)
            return {"stroke": brushes.stroke_public(st, s.doc.tonemap, s.results().get(st.id), s.loaded.scene),
                    "solve": s.last_solve}

        return await state.run(sid, fn)

    @api.post("/api/sessions/{sid}/strokes/{stroke_id}/points", summary="Extend the stroke being painted")
    async def stroke_points(sid: str, stroke_id: StrokeId, body: StrokePointsIn):
        _need_brushes()

        def fn(s):
            i = _find(s.doc, stroke_id)
            old = s.doc.strokes[i]
            if len(old.points) + len(body.points) > MAX_STROKE_POINTS:
                raise IbrushError(f"a stroke holds at most {MAX_STROKE_POINTS} points; start a new one", field="points")
            pts = np.array([q.p for q in body.points])
            xy = [q.xy for q in body.points] if all(q.xy is not None for q in body.points) else None
            st = brushes.extend_stroke(s.loaded.scene, old, pts, xy if old.screen is not None else None)

            def edit(doc: Document):
                doc.strokes[i] = st
                s.solve(doc)
            s.apply("paint stroke", edit, body.gesture)
            return {"stroke": {"id": st.id, "n_vertices": st.n_vertices}, "solve": s.last_solve}

        return await state.run(sid, fn, throttle=True)

    @api.patch("/api/sessions/{sid}/strokes/{stroke_id}", summary="Recolor, toggle or change the brush of a stroke")
    async def stroke_patch(sid: str, stroke_id: StrokeId, body: StrokePatchIn):
        _need_brushes()

        def fn(s):
            i = _find(s.doc, stroke_id)
            st = s.doc.strokes[i]
            labels = []
            if body.color is not None:
                st = st.recolored(_hdr(s, body.color))
                labels.append("recolor")
            if body.enabled is not None:
                st = st.with_enabled(body.enabled)
                labels.append("turn on" if body.enabled else "turn off")
            if body.brush is not None:
                st = st.with_brush(body.brush)
                labels.append(f"make {body.brush}")
            if not labels:
                raise IbrushError("nothing to change (give color, enabled or brush)")

            def edit(doc: Document):
                doc.strokes[i] = st
                s.solve(doc)
            s.apply(f"{' and '.join(labels)} stroke {stroke_id}", edit, body.gesture)

        return await state.run(sid, fn)

    @api.post("/api/sessions/{sid}/strokes/{stroke_id}/move", summary="Drag a stroke along the surface (§4.3)")
    async def stroke_move(sid: str, stroke_id: StrokeId, body: StrokeMoveIn):
        _need_brushes()
        camera = camera_from_request(body.camera.model_dump())

        def fn(s):
            base = s.gesture_base(body.gesture)
            i = _find(base, stroke_id)
            st = brushes.move(s.loaded.scene, base.strokes[i], body.grab, body.to, camera)

            def edit(doc: Document):
                doc.strokes[_find(doc, stroke_id)] = st
                s.solve(doc)
            s.apply(f"move stroke {stroke_id}", edit, body.gesture)

        return await state.run(sid, fn, throttle=True)

    @api.delete("/api/sessions/{sid}/strokes/{stroke_id}", summary="Delete a stroke")
    async def stroke_delete(sid: str, stroke_id: StrokeId):
        _need_brushes()

        def fn(s):
            i = _find(s.doc, stroke_id)

            def edit(doc: Document):
                del doc.strokes[i]
                s.solve(doc)
            s.apply(f"delete stroke {stroke_id}", edit)

        return await state.run(sid, fn)

    @api.post("/api/sessions/{sid}/rotate", summary="Rotation tool: keep the radiance under the cursor (§4.4)")
    async def rotate_tool(sid: str, body: RotateToolIn):
        if not brushes.rotation_available():
            raise IbrushError("this ibrush has no rotation tool (ibrush.rotation)")

        def fn(s):
            nf = len(s.loaded.scene.faces)
            for q in (body.grab, body.to):
                if q.face >= nf:
                    raise IbrushError(f"face {q.face} is outside the mesh ({nf} triangles)", field="face")
                if abs(sum(q.bary) - 1.0) > 0.02:
                    raise IbrushError("barycentric weights must sum to 1", field="bary")
            base = s.gesture_base(body.gesture)
            if s.drag is None or s.drag[0] != body.gesture:
                s.drag = (body.gesture, brushes.rotation_drag(s.loaded, s.eye(), base.lighting, body.grab.face,
                                                              body.grab.bary))
            res = s.drag[1].drag((body.to.face, np.asarray(body.to.bary, float)))

            def edit(doc: Document):
                doc.lighting = res.lighting
                if base.base_lighting is not None:
                    doc.base_lighting = base.base_lighting.rotated(res.R)
                if body.final:
                    _retarget(s, doc)
                    s.drag = None
            s.rotating = not body.final
            s.apply("rotate lighting", edit, body.gesture)
            return {"angles": res.J.tolist(), "error": float(res.error), "iterations": int(res.iterations)}

        return await state.run(sid, fn, throttle=True)

    # ---------------------------------------------------------------- background photograph
    @api.post("/api/sessions/{sid}/background", summary="Composite over a photograph (PNG/JPEG upload)")
    async def background_set(sid: str, file: UploadFile = File(...)):
        s = state.get(sid)
        data = await _read_upload(file, MAX_BACKGROUND_BYTES)
        png = await anyio.to_thread.run_sync(lambda: sanitize_image(data))
        name = f"background-{hashlib.sha256(png).hexdigest()[:12]}.png"

        def fn(s):
            from ..cache import atomic_write

            atomic_write(s.folder / name, png)

            def edit(doc: Document):
                doc.background = name
            s.apply("background photo", edit)

        return await state.run(sid, fn, push=False)

    @api.delete("/api/sessions/{sid}/background", summary="Remove the background photograph")
    async def background_clear(sid: str):
        def fn(s):
            def edit(doc: Document):
                doc.background = None
            s.apply("remove background", edit)

        return await state.run(sid, fn, push=False)

    @api.get("/api/sessions/{sid}/background", summary="The background photograph (PNG)")
    async def background_get(sid: str):
        s = state.get(sid)
        if not s.ready or not s.doc.background:
            return _err(404, "this session has no background photograph")
        return FileResponse(s.folder / s.doc.background, media_type="image/png")

    # ---------------------------------------------------------------- history
    @api.post("/api/sessions/{sid}/undo", summary="Undo the last action")
    async def undo(sid: str):
        return await state.run(sid, lambda s: {"undone": s.undo()})

    @api.post("/api/sessions/{sid}/redo", summary="Redo the last undone action")
    async def redo(sid: str):
        return await state.run(sid, lambda s: {"redone": s.redo()})

    # ---------------------------------------------------------------- export
    @api.get("/api/sessions/{sid}/export/env.exr", summary="The env map as a lat-long EXR (Mitsuba convention)")
    async def export_exr(sid: str, height: Annotated[int, Query(ge=8, le=4096)] = 256):
        s = _ready(state, sid)
        doc = s.doc
        if doc.env is not None:  # an imported map: the edited original at its own resolution
            from .envedit import exr_bytes

            env, meta = s.envs.get(doc.env)
            if meta.get("masked") or not any(st.enabled for st in doc.strokes):
                data = await anyio.to_thread.run_sync(lambda: exr_bytes(env.edited_original()))
                return Response(data, media_type="image/x-exr", headers=_attachment(f"{_stem(s)}_env.exr"))
        data = await anyio.to_thread.run_sync(lambda: env_exr_bytes(doc.lighting, height))
        return Response(data, media_type="image/x-exr", headers=_attachment(f"{_stem(s)}_env.exr"))

    @api.get("/api/sessions/{sid}/export/env.png", summary="The env map tone-mapped (current exposure) as PNG")
    async def export_png(sid: str, height: Annotated[int, Query(ge=8, le=4096)] = 256):
        s = _ready(state, sid)
        data = await anyio.to_thread.run_sync(lambda: env_png_bytes(s.doc.lighting, s.doc.tonemap, height))
        return Response(data, media_type="image/png", headers=_attachment(f"{_stem(s)}_env.png"))

    @api.get("/api/sessions/{sid}/export/mitsuba.zip", summary="The whole Mitsuba scene (XML, PLY, EXR) as a zip")
    async def export_zip(sid: str):
        s = _ready(state, sid)
        data = await anyio.to_thread.run_sync(lambda: mitsuba_zip_bytes(s))
        return Response(data, media_type="application/zip", headers=_attachment(f"{_stem(s)}_mitsuba.zip"))

    @api.get("/api/sessions/{sid}/export/strokes.json", summary="The strokes as an ibrush stroke file")
    async def export_strokes(sid: str):
        s = _ready(state, sid)
        _need_brushes()
        from ..strokes import strokes_to_dict

        d = strokes_to_dict(s.doc.strokes, s.loaded.scene, tonemap=s.doc.tonemap)
        return Response(json.dumps(d, indent=1), media_type="application/json",
                        headers=_attachment(f"{_stem(s)}.strokes.json"))

    @api.get("/api/sessions/{sid}/export/session.json", summary="The session file (document and history)")
    async def export_session(sid: str):
        s = state.get(sid)
        return Response(s.path.read_bytes(), media_type="application/json",
                        headers=_attachment(f"{_stem(s)}_session.json"))

    # ---------------------------------------------------------------- websocket
    @api.websocket("/api/sessions/{sid}/ws")
    async def ws_endpoint(ws: WebSocket, sid: str, dtype: str = "f32"):
        try:
            s = state.get(sid)
        except IbrushError as exc:
            await ws.accept()
            await ws.send_text(json.dumps({"type": "error", "error": str(exc)}))
            await ws.close(code=4404)
            return
        await ws.accept()
        ws.ibrush_dtype = dtype if dtype in ("f32", "f16") else "f32"
        state.sockets.setdefault(sid, set()).add(ws)
        try:
            await ws.send_text(json.dumps({"type": "state", "state": s.public(catalog, state.loader)}))
            if s.ready:
                async with state.lock(sid):
                    frame = await anyio.to_thread.run_sync(lambda: s.frame(ws.ibrush_dtype, 0, True))
                await ws.send_bytes(frame)
            else:
                state.start_loading(s)
            while True:
                msg = await ws.receive()
                if msg["type"] == "websocket.disconnect":
                    break
                reply = handle_ws_message(ws, msg)
                if reply is not None:
                    await ws.send_text(json.dumps(reply))
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            state.sockets.get(sid, set()).discard(ws)

    return api


def handle_ws_message(ws, msg) -> dict | None:
    """Validate and answer one message from the page (JSON text, at most 4 KiB)."""
    if msg.get("bytes") is not None:
        return {"type": "error", "error": "binary messages are not accepted from the page"}
    text = msg.get("text") or ""
    if len(text) > MAX_WS_MESSAGE:
        return {"type": "error", "error": f"message too large (limit {MAX_WS_MESSAGE} bytes)"}
    try:
        m = json.loads(text)
    except json.JSONDecodeError:
        return {"type": "error", "error": "messages must be JSON"}
    if not isinstance(m, dict) or not isinstance(m.get("type"), str):
        return {"type": "error", "error": "messages must be objects with a string 'type'"}
    if m["type"] == "ping":
        t = m.get("t")
        return {"type": "pong", "t": t if isinstance(t, (int, float)) and not isinstance(t, bool) else None}
    if m["type"] == "dtype":
        if m.get("value") not in ("f32", "f16"):
            return {"type": "error", "error": "dtype must be 'f32' or 'f16'"}
        ws.ibrush_dtype = m["value"]
        return {"type": "dtype", "value": ws.ibrush_dtype}
    return {"type": "error", "error": f"unknown message type {m['type'][:40]!r}"}


# ----------------------------------------------------------------------------- worker functions
def _retarget(s: WebSession, doc: Document) -> None:
    """After a rotation: strokes take the colours they show now, so the next solve keeps it."""
    if doc.strokes and s.display is not None and s.display.painter is not None:
        doc.strokes = brushes.retarget(s.display.painter, doc.strokes, doc.lighting)


def _ready(state: App, sid: str) -> WebSession:
    s = state.get(sid)
    if not s.ready:
        raise NotReady("the scene is still loading")
    return s


def _stem(s: WebSession) -> str:
    name = s.loaded.scene.name if s.loaded is not None else "ibrush"
    return re.sub(r"[^A-Za-z0-9_-]+", "_", name)[:40] or "ibrush"


def _attachment(name: str) -> dict:
    return {"Content-Disposition": f'attachment; filename="{name}"', "Cache-Control": "no-store"}


def _rotation(m) -> np.ndarray:
    R = np.asarray(m, float)
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-3 or np.linalg.det(R) < 0.99:
        raise IbrushError("matrix must be a rotation (orthonormal, determinant 1)", field="matrix")
    u, _, vt = np.linalg.svd(R)
    return u @ vt


async def _read_upload(file: UploadFile, limit: int) -> bytes:
    data = await file.read(limit + 1)
    if len(data) > limit:
        raise IbrushError(f"file too large (limit {limit // (1024 * 1024)} MB)", field="file")
    if not data:
        raise IbrushError("the uploaded file is empty", field="file")
    return data


def sanitize_image(data: bytes, max_side: int = 4096) -> bytes:
    """Decode a PNG/JPEG/WebP upload (bounded pixel count), re-encode as an RGB PNG."""
    from PIL import Image, UnidentifiedImageError

    Image.MAX_IMAGE_PIXELS = MAX_IMAGE_PIXELS
    try:
        with Image.open(io.BytesIO(data)) as im:
            if im.format not in ("PNG", "JPEG", "WEBP"):
                raise IbrushError(f"unsupported image type {im.format} (use PNG or JPEG)", field="file")
            if im.width * im.height > MAX_IMAGE_PIXELS:
                raise IbrushError(f"image too large ({im.width} x {im.height} pixels)", field="file")
            im = im.convert("RGB")
            if max(im.size) > max_side:
                im.thumbnail((max_side, max_side), Image.LANCZOS)
            out = io.BytesIO()
            im.save(out, format="PNG")
            return out.getvalue()
    except IbrushError:
        raise
    except (UnidentifiedImageError, OSError, ValueError, Image.DecompressionBombError) as exc:
        raise IbrushError(f"not a readable image ({exc})", field="file") from None


def env_exr_bytes(L, height: int) -> bytes:
    from ..io.images import write_exr

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "env.exr"
        write_exr(p, L.to_latlong(height))
        return p.read_bytes()


def env_png_bytes(L, tm, height: int) -> bytes:
    from PIL import Image

    from ..tonemap import to_uint8

    out = io.BytesIO()
    Image.fromarray(to_uint8(tm, L.to_latlong(height))).save(out, format="PNG")
    return out.getvalue()


def export_camera(s: WebSession):
    """The session's current camera, at the scene camera's pixel count along the long side."""
    cam = camera_from_request(s.camera)
    base = s.loaded.scene.camera
    long_side = max(base.width, base.height)
    k = long_side / max(cam.width, cam.height)
    from dataclasses import replace

    return replace(cam, resolution=(max(8, round(cam.width * k)), max(8, round(cam.height * k))))


def mitsuba_zip_bytes(s: WebSession) -> bytes:
    from ..io.mitsuba_scene import export_folder

    scene = s.loaded.scene.with_camera(export_camera(s))
    env_image = None
    if s.doc.env is not None:  # an imported map: the same choice as the EXR export (and `ibrush solve`)
        env, meta = s.envs.get(s.doc.env)
        if meta.get("masked") or not any(st.enabled for st in s.doc.strokes):
            env_image = env.edited_original()
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "scene"
        export_folder(scene, s.doc.lighting, out, env_image=env_image)
        (out / "lighting.json").write_text(json.dumps(s.doc.lighting.to_dict()))
        (out / "tonemap.json").write_text(json.dumps(s.doc.tonemap.to_dict()))
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
            for f in sorted(out.rglob("*")):
                if f.is_file():
                    z.write(f, f"{_stem(s)}/{f.relative_to(out).as_posix()}")
        return buf.getvalue()


def roi_log_average(s: WebSession, rect, max_samples: int = 96) -> float:
    """Log-average luminance (eq. 14) of the model's pixels inside ``rect`` = (x0, y0, x1, y1)
    canvas pixels, by casting a grid of pixel rays (Mitsuba) and interpolating vertex radiance."""
    from ..raycast import surface_points
    from ..tonemap import log_average_luminance

    cam = camera_from_request(s.camera)
    x0, y0, x1, y1 = rect
    x0, x1 = sorted((float(np.clip(x0, 0, cam.width)), float(np.clip(x1, 0, cam.width))))
    y0, y1 = sorted((float(np.clip(y0, 0, cam.height)), float(np.clip(y1, 0, cam.height))))
    if x1 - x0 < 2 or y1 - y0 < 2:
        raise IbrushError("the region is too small (drag a rectangle over the model)", field="rect")
    nx = int(min(max_samples, max(2, x1 - x0)))
    ny = int(min(max_samples, max(2, y1 - y0)))
    cols, rows = np.meshgrid(np.linspace(x0, x1, nx), np.linspace(y0, y1, ny))
    o, d = cam.pixel_rays(cols.ravel(), rows.ravel())
    _, prim, bary = surface_points(s.loaded.scene, o, d)
    hit = prim >= 0
    if not hit.any():
        raise IbrushError("the region holds no part of the model; drag the rectangle over the model", field="rect")
    I = s.radiance()
    f = s.loaded.scene.faces[prim[hit]]
    rgb = np.einsum("nk,nkc->nc", bary[hit], I[f].astype(np.float64))
    return log_average_luminance(rgb, delta=s.doc.tonemap.delta)
