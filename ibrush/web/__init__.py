"""The interactive Illumination Brush app: a FastAPI server and a plain-ES-module front end.

* :mod:`ibrush.web.catalog` -- which scenes may be opened (built-ins and command-line folders).
* :mod:`ibrush.web.runtime` -- loaded scenes (engine, mesh payload) with a progress report.
* :mod:`ibrush.web.session` -- one design session per tab: document, history, autosave.
* :mod:`ibrush.web.server` -- the HTTP/WebSocket API (``create_app``) and static files.

See ``docs/web-app.md`` for the API and the wire formats.
"""
