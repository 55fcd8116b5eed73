"""The web API by resource, one FastAPI ``APIRouter`` per module; :func:`ibrush.web.server.create_app`
includes them in this order.

* :mod:`.files` -- the page, its static and vendored files, the generated tone-map shader, the
  background photograph.
* :mod:`.scenes` -- server capabilities and the scenes that can be opened.
* :mod:`.sessions` -- create / list / open sessions, the mesh, the view, the tone map, undo and
  redo, and the session WebSocket.
* :mod:`.lighting` -- presets, rotations (light sphere and rotation tool), imported env maps and masks.
* :mod:`.strokes` -- paint, extend, recolour, drag and delete strokes.
* :mod:`.export` -- env map EXR / PNG, the Mitsuba scene zip, the stroke and session files.

Each route is a few lines: validate the request (:mod:`ibrush.web.models`), then call the
session (:mod:`ibrush.web.state`), the painting helpers (:mod:`ibrush.web.painting`) or a library
function, through :meth:`ibrush.web.app.App.run`.
"""
from . import export, files, lighting, scenes, sessions, strokes

ROUTERS = [files.router, scenes.router, sessions.router, lighting.router, strokes.router, export.router]
