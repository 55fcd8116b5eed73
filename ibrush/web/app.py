"""The web app's server state: the scene catalog, the scene loader, the open sessions (one per
tab, at most :data:`MAX_SESSIONS_IN_MEMORY` kept in memory), their locks and their WebSockets.

:meth:`App.run` is how every route changes a session: the action runs in a worker thread under
the session's asyncio lock, then the radiance frame and the state go to the session's sockets.
The action has :data:`ACTION_SECONDS` (the ``action_seconds`` of :class:`App`) to finish: past
them its next checkpoint stops it (:mod:`ibrush.core.cancel`, the session as it was, a 503), so no
request holds a session's lock much longer. An env-map import decodes, splits and fits the upload
before it takes the lock, within :data:`IMPORT_SECONDS` (``import_seconds``), stopped the same way.
"""
from __future__ import annotations

import asyncio
import contextlib
import contextvars
import json
import math
import os
import re
import time
from pathlib import Path

import anyio

from ..core.cancel import deadline
from ..core.errors import IbrushError, SaveError
from .catalog import SceneCatalog
from .exportbudget import ExportSlot
from .models import EXPORT_WAIT_SECONDS, MAX_EXPORT_WORK
from .runtime import SceneLoader
from .state import WebSession, check_session_id, new_session_id, preview_frame, read_session_header

MAX_SESSIONS_IN_MEMORY = 64
#: seconds one action may hold its session (:meth:`App.run`): the longest the app does (a key-light
#: search, a solve on a 642-lobe grid) takes a few seconds on the 2-core machine; a cold solve at the
#: painted-vertex limit (:data:`ibrush.web.models.MAX_PAINTED_VERTICES`) took 11.3 s (docs/web-app.md,
#: validation/bounded.py)
ACTION_SECONDS = 30.0
#: seconds an env-map import's decode, light split, lobe-count choice and fit may take (before the
#: session's lock, which it then holds for :data:`ACTION_SECONDS` at most): the largest map the limits
#: let in (4096 x 2048) took 27 s at load 1 and 121 s at load 13 on the 2-core machine
IMPORT_SECONDS = 120.0


def default_session_root() -> Path:
    """Where sessions are saved: ``$IBRUSH_SESSIONS``, else ``$XDG_DATA_HOME/ibrush/sessions``
    (``~/.local/share/ibrush/sessions``)."""
    env = os.environ.get("IBRUSH_SESSIONS")
    if env:
        return Path(env)
    base = os.environ.get("XDG_DATA_HOME") or (Path.home() / ".local" / "share")
    return Path(base) / "ibrush" / "sessions"


#: the tab a request comes from (its ``X-Ibrush-Tab`` header; set by the routes' dependency)
REQUEST_TAB: contextvars.ContextVar[str | None] = contextvars.ContextVar("ibrush_request_tab", default=None)
TAB_ID = re.compile(r"^[A-Za-z0-9_-]{1,40}$")


def to_json(msg) -> str:
    """``msg`` as strict JSON text: a non-finite number (which ``json.dumps`` would write as the
    invalid ``NaN`` / ``Infinity``) becomes ``null``. Every WebSocket message goes through it."""
    try:
        return json.dumps(msg, allow_nan=False)
    except ValueError:
        return json.dumps(_finite(msg), allow_nan=False)


def _finite(x):
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


class NotFound(IbrushError):
    pass


class NotReady(IbrushError):
    pass


class App:
    """Server state: the catalog, the scene loader, the sessions and their sockets."""

    def __init__(self, catalog: SceneCatalog, session_root: Path, default_scene: str | None = None,
                 export_work: float = MAX_EXPORT_WORK, export_wait: float = EXPORT_WAIT_SECONDS,
                 action_seconds: float = ACTION_SECONDS, import_seconds: float = IMPORT_SECONDS):
        self.catalog = catalog
        self.action_seconds = float(action_seconds)
        self.import_seconds = float(import_seconds)
        self.export_work = float(export_work)  # lobe evaluations one image export may cost
        self.export_slot = ExportSlot(1, export_wait)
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
        try:
            s.save()
        except SaveError:
            with contextlib.suppress(OSError):
                s.folder.rmdir()  # leave no empty folder behind
            raise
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
                d = read_session_header(f)
                out.append({"id": d["id"], "scene_id": d["scene_id"], "updated": d.get("updated") or 0,
                            "strokes": d["strokes"], "clients": len(self.sockets.get(d["id"], ()))})
            except (IbrushError, KeyError, TypeError):
                continue
        out.sort(key=lambda r: -r["updated"])
        return out[:limit]

    def load_failure(self, sid) -> str | None:
        """Why session ``sid``'s scene cannot be opened (its load failed: e.g. a mesh with NaN
        coordinates, a scene no longer in the catalog), or ``None`` while it loads or once ready."""
        s = self.sessions.get(sid) if isinstance(sid, str) else None
        if s is None or s.ready:
            return None
        p = self.loader.progress(s.scene_id)
        if p is not None and p.error:
            return f"this session's scene could not be opened: {p.error}"
        if (p is None or p.done) and not s.attached and s.warnings:
            return f"this session's scene could not be opened: {s.warnings[-1]}"
        return None

    # ---------------------------------------------------------------- scene loading
    def preload(self) -> None:
        """Start loading, in a worker thread, the scene a page will most likely open next: the
        scene of the most recently saved session (a page reopening it after a restart or a crash),
        else the default scene. ``ibrush serve`` calls it at start-up, so the page does not wait
        for the scene's precompute to be read back."""
        recent = self.recent(1)
        try:
            self.loader.start(self.catalog.get(recent[0]["scene_id"] if recent else self.default_scene))
        except IbrushError:
            pass  # a scene no longer in the catalog is reported when a page opens it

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
        """Forward the scene's loading progress to the session's sockets; send the preview frame as soon
        as there is one, attach the session when the scene is loaded (coarse or full) and move it onto the
        full engine when the coarse one is replaced (:mod:`ibrush.web.runtime`)."""
        last = None

        async def forward(p) -> None:  # each new state of the progress, once
            nonlocal last
            pub = p.public()
            if pub != last:
                await self.broadcast_json(s.id, {"type": "progress", **pub})
                last = pub

        previewed = False
        while True:
            p = self.loader.progress(s.scene_id)
            if p is None:
                return
            await forward(p)
            if p.error:
                return
            if not previewed and not s.attached and self.loader.preview(s.scene_id) is not None:
                previewed = True
                await self.push_preview(s)
            if p.done:
                break
            await asyncio.sleep(0.1)
        loaded = self.loader.get(s.scene_id)
        async with self.lock(s.id):
            if not s.attached:
                def attach():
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
        while s.loaded is not None and s.loaded.refining:
            p = self.loader.progress(s.scene_id)
            if p is None or p.error:
                return
            await forward(p)
            full = self.loader.get(s.scene_id)
            if full is not None and not full.refining:
                async with self.lock(s.id):
                    await anyio.to_thread.run_sync(lambda: s.refine(full))
                await self.broadcast_state(s)
                await self.push(s, fresh=True)
                return
            await asyncio.sleep(0.1)

    # ---------------------------------------------------------------- sockets
    async def broadcast_json(self, sid: str, msg: dict) -> None:
        text = to_json(msg)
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

    async def push_preview(self, s: WebSession) -> None:
        """Send the scene's preview frame (its unshadowed radiance, :class:`ibrush.web.runtime.Preview`) to the
        sockets of a session that is not attached yet."""
        pv = self.loader.preview(s.scene_id)
        for ws in list(self.sockets.get(s.id, ())):
            if pv is None or s.attached:
                return
            try:
                await ws.send_bytes(preview_frame(pv, getattr(ws, "ibrush_dtype", "f32")))
            except Exception:
                self.sockets.get(s.id, set()).discard(ws)

    # ---------------------------------------------------------------- running actions
    async def run(self, sid: str, fn, *, push: bool = True, tag: int = 0, fresh: bool = False, ready=True,
                  throttle: bool = False):
        """Run ``fn(session)`` in a worker thread under the session's lock, within
        :attr:`action_seconds` (:func:`ibrush.core.cancel.deadline`); then broadcast (the radiance
        frame, then the state; ``throttle`` for the steps of a drag). The request's tab
        (:data:`REQUEST_TAB`) is named in the history entry the action makes."""
        s = self.get(sid)
        tab = REQUEST_TAB.get()
        if ready and not s.ready:
            raise NotReady("the scene is still loading; wait for the progress bar to finish")

        def bounded():
            s.tab = tab
            mark = s.mark()
            with deadline(self.action_seconds, "the action"):
                try:
                    return fn(s)
                except (SaveError, OSError):  # memory stays what the disk has (the 500's "left as it was" holds)
                    s.rollback(mark)
                    raise
        async with self.lock(sid):
            result = await anyio.to_thread.run_sync(bounded)
            if push:
                await self.push(s, tag=tag, fresh=fresh)
        await self.broadcast_state(s, throttle=throttle)
        return result
