"""Shared fixtures. Tests use a private cache folder so they never trust a user's cache."""
from __future__ import annotations

import functools
import os
from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
SHARED_DATA = SHARED / "data"

os.environ.setdefault("IBRUSH_CACHE", str(Path(__file__).resolve().parents[1] / ".cache" / "test-cache"))


def shared_file(*parts) -> Path:
    """A file under ../shared/data, or skip the test cleanly where it is absent (users lack it)."""
    p = SHARED_DATA.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"{p} is not present (../shared is only on the project's machines)")
    return p


@pytest.hookimpl(trylast=True)
def pytest_collection_modifyitems(items):
    """Every test has a node id of its own. schemathesis's items (one per API operation) carry the
    operation in their name but share one node id; the suite runs on two pytest-xdist workers, and the
    controller, which tracks tests by node id, ran one of the 36 (35 operations were never fuzzed, and
    nothing said so). Their ids get the name back; any other duplicate stops the collection."""
    from _pytest.nodeid import NodeId  # pytest 9's structured ids (pinned in pyproject.toml)

    for item in items:
        if type(item).__name__ == "SchemathesisFunction" and not item.nodeid.endswith(item.name):
            item._id = NodeId.parse(f"{item.parent.nodeid}::{item.name}")
    seen: dict[str, int] = {}
    for item in items:
        seen[item.nodeid] = seen.get(item.nodeid, 0) + 1
    dup = sorted(k for k, n in seen.items() if n > 1)
    if dup:
        raise pytest.UsageError(f"{len(dup)} test node ids are not unique (xdist would run one of each): {dup[:5]}")


CHROMIUM = "/usr/bin/chromium"


def require_browser():
    """Skip the calling test module (module level) unless the page can run: Debian's Chromium,
    the PyPI ``playwright`` package and three.js in ibrush/web/node_modules. Returns
    ``playwright.sync_api``."""
    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} is not installed (make setup installs Debian's chromium)", allow_module_level=True)
    api = pytest.importorskip("playwright.sync_api", reason="the PyPI 'playwright' package is not installed")
    three = Path(__file__).resolve().parents[1] / "ibrush" / "web" / "node_modules" / "three" / "build" / "three.module.js"
    if not three.exists():
        pytest.skip("three.js is not installed in ibrush/web/node_modules (make setup runs npm ci)",
                    allow_module_level=True)
    return api


# ----------------------------------------------------------------------------- scenes and engines
def _frozen(scene):
    """``scene`` with its arrays read-only: a test that writes into a shared scene fails at once
    instead of changing what later tests see."""
    for name in ("vertices", "faces", "normals", "vertex_part"):
        getattr(scene, name).setflags(write=False)
    return scene


@functools.cache
def scene_of(spec: str):
    """The scene ``load_scene(spec)`` (``builtin:NAME``, ``scenes/NAME.toml``, a name in ``scenes/``, a
    mesh path), loaded once per test run and shared by every test and helper that asks for the same
    spec. Its arrays are read-only; a test that changes a scene (its camera) takes
    ``scene.with_camera(...)`` or builds its own."""
    from ibrush.geometry.scene import load_scene

    return _frozen(load_scene(spec))


@pytest.fixture(scope="session")
def shared_scene():
    """``shared_scene(spec)`` -> :func:`scene_of` ``(spec)``."""
    return scene_of


@pytest.fixture(scope="session")
def shared_engine(shared_scene):
    """``shared_engine(spec)`` -> ``(scene, engine)``: the shared scene and its process-cached PRT engine
    (``engine_for(scene, progress=False)``: visibility at the scene's resolution, 642 T-SRBFs)."""
    from ibrush.engine.pipeline import engine_for

    def get(spec: str):
        sc = shared_scene(spec)
        return sc, engine_for(sc, progress=False)

    return get


@pytest.fixture(scope="session")
def sphere_scene(shared_scene):
    """``builtin:sphere``: an icosphere of radius 1 (2,562 vertices), diffuse 0.7."""
    return shared_scene("builtin:sphere")


@pytest.fixture(scope="session")
def sphere_plane(shared_scene):
    """``builtin:sphere_above_plane``: a diffuse sphere (r 0.5 at y 1.5) over an 8 x 8 plane."""
    return shared_scene("builtin:sphere_above_plane")


@pytest.fixture(scope="session")
def glossy_scene(shared_scene):
    """``scenes/glossy_sphere.toml``: a rough-plastic sphere."""
    return shared_scene("scenes/glossy_sphere.toml")


# ----------------------------------------------------------------------------- the web app in-process
@pytest.fixture(scope="module")
def session_root(tmp_path_factory):
    """A session folder for one test module's web app (a test restarts the app on it)."""
    return tmp_path_factory.mktemp("sessions")


@pytest.fixture(scope="module")
def client(session_root):
    """The web app on ``builtin:sphere`` (sessions under ``session_root``) served for one test module
    (:func:`apptools.serve_app`), stopped after it. A module that needs another app defines its own
    ``client``; ``session`` then opens on that one."""
    from apptools import serve_app

    with serve_app(session_root) as c:
        yield c


@pytest.fixture(scope="module")
def session(client):
    """``(sid, state)``: one ready ``builtin:sphere`` session of the module's ``client``."""
    from apptools import open_session

    return open_session(client)


# ----------------------------------------------------------------------------- the page in a browser
@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """``ibrush serve sphere`` in a subprocess on a free port for one test module (restartable:
    :class:`pagetools.Server`), killed after it."""
    from ibrush.web.bench import free_port
    from pagetools import Server

    srv = Server(tmp_path_factory.mktemp("web") / "sessions", free_port())
    srv.start()
    yield srv
    srv.kill()


@pytest.fixture(scope="module")
def browser():
    """Headless Chromium (Playwright) for one test module, closed after it (modules that start their
    own Playwright, :func:`ibrush.web.bench.served_page`, must not overlap one still running)."""
    api = require_browser()
    from ibrush.web.bench import CHROMIUM_ARGS

    pw = api.sync_playwright().start()
    b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
    yield b
    b.close()
    pw.stop()


@pytest.fixture(scope="module")
def context(browser):
    ctx = browser.new_context(viewport={"width": 1280, "height": 800}, accept_downloads=True)
    yield ctx
    ctx.close()


@pytest.fixture(scope="module")
def page(context, server):
    """The app's page on ``server``, ready; its uncaught errors collect in ``page.errors``."""
    from pagetools import RESULTS, wait_page_ready

    RESULTS.mkdir(parents=True, exist_ok=True)
    pg = context.new_page()
    pg.errors = []
    pg.on("pageerror", lambda e: pg.errors.append(str(e)))
    pg.goto(server.url + "/")
    wait_page_ready(pg)
    yield pg
