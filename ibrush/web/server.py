"""The web app's HTTP and WebSocket API (FastAPI) and its static front end.

``create_app(...)`` builds the application; ``ibrush serve`` runs it on uvicorn bound to
127.0.0.1. The routes live by resource in :mod:`ibrush.web.routes` (files, scenes, sessions,
lighting, strokes, export); the server state (sessions, locks, sockets) is
:class:`ibrush.web.app.App`. Every request body is a validated pydantic model
(:mod:`ibrush.web.models`: types, sizes, ranges; the OpenAPI schema at ``/openapi.json``
describes them all); request bodies are capped in size by :class:`BodyLimit`; scenes are opened
only by catalog id (:mod:`ibrush.web.catalog`).

Errors come back as ``{"error": "<one clear sentence>"}`` with status 400 (bad input, the
session is unchanged; also every action on a session whose scene could not be opened, with the
reason), 404 (no such session / stroke), 409 (not ready yet), 413 (too large),
422 (a malformed request, with the offending field named) or 503 with ``Retry-After`` (an image
export waited too long for its turn, :mod:`ibrush.web.exportbudget`; an action stopped past its
deadline or by the server's shutdown, :mod:`ibrush.core.cancel`; a save that failed for another
reason than a full disk), 507 (the disk is full: the change was undone, the session is as last
saved; it opens read-only until a save works again).
"""
from __future__ import annotations

import json
from pathlib import Path

from fastapi import FastAPI
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from ..core.cancel import Cancelled
from ..core.errors import IbrushError, SaveError
from .app import ACTION_SECONDS, IMPORT_SECONDS, App, NotFound, NotReady, default_session_root
from .catalog import SceneCatalog
from .exportbudget import Busy
from .models import EXPORT_WAIT_SECONDS, MAX_BACKGROUND_BYTES, MAX_ENVMAP_BYTES, MAX_EXPORT_WORK, MAX_JSON_BODY
from .openapi_links import add_links
from .routes import ROUTERS
from .routes.common import err as _err
from .routes.files import STATIC_DIR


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
        over = False  # a body without Content-Length (chunked) went past the limit
        answered = False

        async def limited():
            nonlocal seen, over
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > limit:
                    over = True
                    raise _TooLarge()
            return msg

        async def guarded(msg):
            # the form parser turns any failure of receive() into its own 400 "error parsing the
            # body": once the limit is passed, whatever the app answers becomes the 413
            nonlocal answered
            if over:
                if msg["type"] == "http.response.start" and not answered:
                    answered = True
                    await _too_large(send, limit)
                return
            answered = answered or msg["type"] == "http.response.start"
            await send(msg)

        try:
            await self.app(scope, limited, guarded)
        except _TooLarge:
            if not answered:
                await _too_large(send, limit)


class _TooLarge(Exception):
    pass


async def _too_large(send, limit):
    body = json.dumps({"error": f"request body too large (limit {limit // (1024 * 1024)} MB)"}).encode()
    await send({"type": "http.response.start", "status": 413,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})


def _allowed_methods(api, scope) -> list[str]:
    """The methods some route serves at the request's path (Starlette's 405 names only the first
    route's, and a path such as ``.../background`` is three routes: GET, POST and DELETE)."""
    return [m for m in ("DELETE", "GET", "HEAD", "PATCH", "POST", "PUT")
            if any(route.matches({**scope, "method": m})[0] == Match.FULL for route in api.router.routes)]


def create_app(catalog: SceneCatalog | None = None, session_root=None, default_scene: str | None = None,
               export_work: float = MAX_EXPORT_WORK, export_wait: float = EXPORT_WAIT_SECONDS,
               action_seconds: float = ACTION_SECONDS, import_seconds: float = IMPORT_SECONDS) -> FastAPI:
    """The FastAPI application (see the module docstring and docs/web-app.md). ``export_work``
    (lobe evaluations) and ``export_wait`` (seconds) bound the image downloads
    (:mod:`ibrush.web.exportbudget`), ``action_seconds`` how long one action may hold its session
    (:meth:`ibrush.web.app.App.run`), ``import_seconds`` how long an env-map import may work before it."""
    catalog = catalog or SceneCatalog()
    session_root = session_root or default_session_root()
    state = App(catalog, Path(session_root), default_scene, export_work, export_wait, action_seconds, import_seconds)
    api = FastAPI(title="ibrush", version="1", description="The Illumination Brush web app: paint on a model, "
                  "get the environment lighting. Binary radiance frames stream over the session WebSocket.",
                  docs_url=None, redoc_url=None)  # their pages load from a CDN; /openapi.json stays
    api.state.ibrush = state
    api.add_middleware(BodyLimit, default=MAX_JSON_BODY,
                       limits={"/background": MAX_BACKGROUND_BYTES + 65536, "/lighting/envmap": MAX_ENVMAP_BYTES + 65536,
                               "/lighting/mask": MAX_BACKGROUND_BYTES + 65536})

    @api.exception_handler(NotFound)
    async def _nf(request, exc):
        return _err(404, str(exc))

    @api.exception_handler(NotReady)
    async def _nr(request, exc):  # 409 while the scene loads; 400 with the reason once its load failed
        failed = state.load_failure(request.path_params.get("sid"))
        return _err(400, failed) if failed else _err(409, str(exc))

    @api.exception_handler(Busy)
    async def _busy(request, exc):
        r = _err(503, str(exc))
        r.headers["Retry-After"] = str(exc.retry_after)
        return r

    @api.exception_handler(Cancelled)
    async def _cancelled(request, exc):  # raised before the change was committed: nothing changed
        r = _err(503, str(exc))
        r.headers["Retry-After"] = "1"
        return r

    @api.exception_handler(SaveError)
    async def _unsaved(request, exc):  # the change was undone: 507 when the disk is full, else 503
        r = _err(507 if exc.full else 503, str(exc))
        r.headers["Retry-After"] = "10"
        return r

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
    async def _http(request, exc):  # its headers kept; a 405's Allow names every method of the path
        r = _err(exc.status_code, str(exc.detail))
        r.headers.update(exc.headers or {})
        if exc.status_code == 405:
            r.headers["Allow"] = ", ".join(_allowed_methods(api, request.scope))
        return r

    @api.exception_handler(Exception)
    async def _any(request, exc):
        return _err(500, f"internal error ({type(exc).__name__}: {exc}); the session was left as it was")

    api.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    for router in ROUTERS:
        api.include_router(router)
    _openapi = api.openapi

    def openapi_with_links():  # links from a painted stroke to its edits (stateful fuzzing)
        if api.openapi_schema is None:
            api.openapi_schema = add_links(_openapi())
        return api.openapi_schema
    api.openapi = openapi_with_links
    return api
