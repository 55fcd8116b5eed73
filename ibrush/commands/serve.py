"""``ibrush serve [SCENE] [--scenes DIR ...] [--host] [--port]``: the interactive web app."""
from __future__ import annotations

import threading
import time
import webbrowser
from pathlib import Path


#: seconds the server waits on SIGTERM for the requests in flight (they stop at their next checkpoint)
STOP_SECONDS = 3


def cmd_serve(args):
    import uvicorn

    from ..core import cancel
    from ..core.errors import IbrushError
    from ..core.threads import SERVER_BLAS_THREADS, limit_blas_threads
    from ..web.app import default_session_root
    from ..web.catalog import SceneCatalog
    from ..web.server import create_app

    if not 0 <= args.port <= 65535:
        raise IbrushError("must be in 0..65535", field="--port")
    blas = SERVER_BLAS_THREADS if args.blas_threads is None else args.blas_threads
    if blas < 1:
        raise IbrushError("must be >= 1", field="--blas-threads")
    limit_blas_threads(blas)
    catalog = SceneCatalog(args.scenes or (), [args.scene] if args.scene else ())
    root = Path(args.sessions) if args.sessions else default_session_root()
    app = create_app(catalog, root, catalog.default_id())
    # load the default scene while the server starts: a page reopening its session after a
    # restart (or a crash) finds the engine ready instead of waiting for it
    app.state.ibrush.preload()
    host = args.host
    url = f"http://{'127.0.0.1' if host in ('0.0.0.0', '') else host}:{args.port}/"
    if host not in ("127.0.0.1", "localhost", "::1"):
        print(f"warning: listening on {host}: anyone who can reach this machine can use the app")
    class _Server(uvicorn.Server):
        def handle_exit(self, sig, frame):
            cancel.shutdown()
            super().handle_exit(sig, frame)

    # SIGTERM / Ctrl+C: the work in flight stops at its next checkpoint (ibrush.core.cancel, each
    # answered 503, nothing changed) and the server waits at most STOP_SECONDS for it
    config = uvicorn.Config(app, host=host, port=args.port, log_level="warning", ws_max_size=1 << 16,
                            timeout_graceful_shutdown=STOP_SECONDS)
    server = _Server(config)

    if not args.no_browser:
        def open_browser():
            for _ in range(100):
                if server.started:
                    break
                time.sleep(0.1)
            try:
                webbrowser.open(url)
            except Exception:
                pass

        threading.Thread(target=open_browser, daemon=True).start()

    if args.port == 0:
        # print the real port once the socket is bound
        def report():
            for _ in range(300):
                if server.started and server.servers:
                    port = server.servers[0].sockets[0].getsockname()[1]
                    print(f"ibrush: serving on http://127.0.0.1:{port}/  (sessions in {root})", flush=True)
                    return
                time.sleep(0.05)

        threading.Thread(target=report, daemon=True).start()
    else:
        print(f"ibrush: serving on {url}  (sessions in {root}; Ctrl+C to stop)", flush=True)
    server.run()
    return 0


def register(sub):
    p = sub.add_parser("serve", help="the interactive Illumination Brush app in the browser")
    p.add_argument("scene", nargs="?", help="scene .toml, mesh file or built-in scene name to open (default: statue)")
    p.add_argument("--scenes", action="append", metavar="DIR",
                   help="a folder of scene files / meshes to offer in the scene chooser (repeatable)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8765, help="port (default 8765; 0 picks a free one)")
    p.add_argument("--sessions", metavar="DIR", help="where sessions are saved (default ~/.local/share/ibrush/sessions)")
    p.add_argument("--no-browser", action="store_true", help="do not open a browser")
    p.add_argument("--blas-threads", type=int, default=None,
                   help="BLAS threads (default 1, ibrush.core.threads.SERVER_BLAS_THREADS: the app's many small "
                        "products run fastest on one)")
    p.set_defaults(func=cmd_serve)
