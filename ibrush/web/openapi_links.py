"""OpenAPI links (``/openapi.json``): which response values feed which operations, so a
stateful tester (schemathesis) reaches every operation with a valid request: it paints a stroke
and then extends, moves, recolours and deletes *that* stroke instead of guessing ids, takes the
session's strokes for the key light, imports a map it exported and masks it by its groups overlay.
Added to the generated schema by :func:`add_links`, which also declares the binary downloads as
what they are (:data:`BINARY`: their media type, a binary string, not FastAPI's default JSON) and
the error answers every operation gives (:data:`ERRORS`)."""
from __future__ import annotations

from .models import EXAMPLE_CAMERA, EXAMPLE_STROKE

SESSION = "/api/sessions/{sid}"
STROKE = SESSION + "/strokes/{stroke_id}"
SAME = {"sid": "$request.path.sid"}
STROKE_ID = {**SAME, "stroke_id": "$response.body#/stroke/id"}
#: the most recent session of ``GET /api/sessions``
RECENT = {"sid": "$response.body#/sessions/0/id"}
#: an env-map download of 64 rows (within any export budget)
SMALL = {**SAME, "query.height": 64}
#: a file in the producer's response body, as the upload's ``file`` part (a stateful tester needs a
#: deserializer for the binary media types to follow it: tests/test_web_fuzz.py registers one)
ITS_FILE = {"file": "$response.body"}

#: what a session that exists (``GET /api/sessions/{sid}``) can do next: every operation on it, the
#: bodies a valid example on the default scene (builtin:sphere, :data:`~ibrush.web.models.EXAMPLE_STROKE`);
#: the key light takes the session's first stroke as lit and its second as shadow
_SESSION_OPS = {
    "GetMesh": ("get", SESSION + "/mesh", SAME, None),
    "GetLighting": ("get", SESSION + "/lighting", SAME, None),
    "PaintStroke": ("post", SESSION + "/strokes", SAME, EXAMPLE_STROKE),
    "SetCamera": ("put", SESSION + "/camera", SAME, {"camera": EXAMPLE_CAMERA}),
    "SetExposure": ("put", SESSION + "/tonemap", SAME, {"key": 0.18}),
    "PickColor": ("post", SESSION + "/color", SAME, {"srgb": [1.0, 0.5, 0.2]}),
    "Undo": ("post", SESSION + "/undo", SAME, None),
    "SetSolver": ("post", SESSION + "/solver", SAME, {"solver": "paper"}),
    "StartFromPreset": ("post", SESSION + "/lighting/preset", SAME, {"name": "sky"}),
    "RotateLighting": ("post", SESSION + "/lighting/rotate", SAME,
                       {"matrix": [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]}),
    "RotationTool": ("post", SESSION + "/rotate", SAME,
                     {"grab": {"face": 0, "bary": [0.3, 0.3, 0.4]}, "to": {"face": 5, "bary": [0.3, 0.3, 0.4]},
                      "gesture": "rotate1", "final": True}),
    "KeyLight": ("post", SESSION + "/lighting/keylight", SAME,
                 {"lit": ["$response.body#/strokes/0/id"], "shadow": ["$response.body#/strokes/1/id"]}),
    "GetBackground": ("get", SESSION + "/background", SAME, None),
    "ClearBackground": ("delete", SESSION + "/background", SAME, None),
    "ExportEnvExr": ("get", SESSION + "/export/env.exr", SMALL, None),
    "ExportEnvPng": ("get", SESSION + "/export/env.png", SMALL, None),
    "ExportRender": ("get", SESSION + "/export/render.png", {**SAME, "query.long_side": 64}, None),
    "ImportedGroups": ("get", SESSION + "/lighting/groups.png", SAME, None),
    "ExportMitsuba": ("get", SESSION + "/export/mitsuba.zip", SAME, None),
    "ExportStrokes": ("get", SESSION + "/export/strokes.json", SAME, None),
    "ExportSession": ("get", SESSION + "/export/session.json", SAME, None),
    "ExportSessionZip": ("get", SESSION + "/export/session.zip", SAME, None),
}

#: (path, method) of the producing operation -> {link name: (method, path, parameters, request body or None)}
LINKS = {
    ("/api/info", "get"): {"NewSession": ("post", "/api/sessions", {}, {"scene": "$response.body#/default_scene"})},
    ("/api/scenes", "get"): {"NewSession": ("post", "/api/sessions", {}, {"scene": "$response.body#/default"})},
    ("/api/sessions", "get"): {  # the most recent session
        "GetSession": ("get", SESSION, RECENT, None),
        "ExportItsMap": ("get", SESSION + "/export/env.exr", {**RECENT, "query.height": 64}, None),
        "ItsGroups": ("get", SESSION + "/lighting/groups.png", RECENT, None),
    },
    ("/api/sessions", "post"): {
        "GetSession": ("get", SESSION, {"sid": "$response.body#/id"}, None),
    },
    (SESSION, "get"): _SESSION_OPS,
    (SESSION + "/strokes", "post"): {
        "ExtendStroke": ("post", STROKE + "/points", STROKE_ID, {"points": [{"p": [0.3, 0.15, 0.94]}]}),
        "RecolorStroke": ("patch", STROKE, STROKE_ID, {"color": {"srgb": [0.2, 0.5, 1.0]}}),
        "MoveStroke": ("post", STROKE + "/move", STROKE_ID,
                       {"grab": "$request.body#/points/0/p", "to": [0.3, 0.15, 0.94], "camera": "$request.body#/camera"}),
        "DeleteStroke": ("delete", STROKE, STROKE_ID, None),
        "PaintAnother": ("post", SESSION + "/strokes", SAME, EXAMPLE_STROKE),
        "SessionAfterPaint": ("get", SESSION, SAME, None),
        "UndoStroke": ("post", SESSION + "/undo", SAME, None),
        "ViewFromItsCamera": ("put", SESSION + "/camera", SAME, {"camera": "$request.body#/camera"}),
        "ExposeForItsView": ("post", SESSION + "/tonemap/roi", SAME,
                             {"camera": "$request.body#/camera", "rect": [0.0, 0.0, 1e5, 1e5]}),
    },
    (SESSION + "/undo", "post"): {"Redo": ("post", SESSION + "/redo", SAME, None)},
    # a map exported is a map to import; the imported map's groups overlay is a mask of its groups;
    # an image exported is a background photo
    (SESSION + "/export/env.exr", "get"): {"ImportIt": ("post", SESSION + "/lighting/envmap", SAME, ITS_FILE)},
    (SESSION + "/lighting/envmap", "post"): {"ItsGroups": ("get", SESSION + "/lighting/groups.png", SAME, None)},
    (SESSION + "/lighting/groups.png", "get"): {"MaskByIt": ("post", SESSION + "/lighting/mask", SAME, ITS_FILE)},
    (SESSION + "/export/render.png", "get"): {"BackgroundIt": ("post", SESSION + "/background", SAME, ITS_FILE)},
    (SESSION + "/export/env.png", "get"): {"BackgroundIt": ("post", SESSION + "/background", SAME, ITS_FILE)},
    (SESSION + "/background", "post"): {"GetBackground": ("get", SESSION + "/background", SAME, None),
                                        "ClearBackground": ("delete", SESSION + "/background", SAME, None)},
}

#: upload operations -> the file name their ``file`` part is declared with (a generated file then goes
#: to the decoder that name selects, as a user's would)
UPLOAD_NAMES = {SESSION + "/lighting/envmap": "env.exr"}


#: path of a GET whose 200 is a file -> its media type
BINARY = {
    SESSION + "/export/env.exr": "image/x-exr",
    SESSION + "/export/env.png": "image/png",
    SESSION + "/export/render.png": "image/png",
    SESSION + "/export/mitsuba.zip": "application/zip",
    SESSION + "/export/session.zip": "application/zip",
    SESSION + "/background": "image/png",
    SESSION + "/lighting/groups.png": "image/png",
    SESSION + "/mesh": "application/octet-stream",
}


#: the error answers every operation may give (the body ``{"error": "<one sentence>"}``,
#: :func:`ibrush.web.server.create_app`'s handlers); 413 only where a body is sent
ERRORS = {
    "400": "refused: the reason, naming the field or the limit (nothing changed)",
    "404": "no such session or stroke",
    "409": "the scene is still loading",
    "413": "request body too large (the limit named)",
    "422": "invalid request: the field and what is wrong with it",
    "503": "busy (an export slot) or over the action's time: nothing changed; retry after Retry-After seconds",
    "507": "the disk is full: the change was undone; retry after Retry-After seconds",
}
_ERROR = {"type": "object", "required": ["error"], "properties": {"error": {"type": "string"}}}


def _declare_errors(schema: dict) -> None:
    """Every ``/api`` operation's error answers (:data:`ERRORS`) declared, as ``{"error": str}``
    (FastAPI declares only its own 422 body, which this server does not send)."""
    schema.setdefault("components", {}).setdefault("schemas", {})["Error"] = _ERROR
    ref = {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}
    retry = {"Retry-After": {"description": "seconds", "schema": {"type": "string"}}}
    for path, item in schema.get("paths", {}).items():
        if not path.startswith("/api/"):
            continue
        for op in item.values():
            responses = op.setdefault("responses", {})
            for code, text in ERRORS.items():
                if code == "413" and "requestBody" not in op:
                    continue
                responses[code] = {"description": text, "content": ref}
                if code in ("503", "507"):
                    responses[code]["headers"] = retry


def add_links(schema: dict) -> dict:
    """``schema`` (a FastAPI OpenAPI dict) with :data:`LINKS` on the producers' 200 responses, the
    :data:`BINARY` responses declared as such and the error answers as they are (:data:`ERRORS`)."""
    paths = schema.get("paths", {})
    _declare_errors(schema)
    for path, media in BINARY.items():
        op = paths.get(path, {}).get("get")
        if op is not None:
            ok = op.setdefault("responses", {}).setdefault("200", {"description": "OK"})
            ok["content"] = {media: {"schema": {"type": "string", "format": "binary"}}}
    for path, filename in UPLOAD_NAMES.items():
        op = paths.get(path, {}).get("post")
        form = (op or {}).get("requestBody", {}).get("content", {}).get("multipart/form-data")
        if form is not None:
            form["encoding"] = {"file": {"headers": {"Content-Disposition": {
                "schema": {"type": "string", "example": f'form-data; name="file"; filename="{filename}"'}}}}}
    for (path, method), links in LINKS.items():
        op = paths.get(path, {}).get(method)
        if op is None:
            continue
        out = {}
        for name, (tm, tp, params, body) in links.items():
            target = paths.get(tp, {}).get(tm)
            if target is None or "operationId" not in target:
                continue
            out[name] = {"operationId": target["operationId"], "parameters": dict(params)}
            if body is not None:  # the whole body (a tester's generated fields and list items not merged into it)
                out[name]["requestBody"] = body
                out[name]["x-schemathesis"] = {"merge_body": False}
        op.setdefault("responses", {}).setdefault("200", {"description": "OK"})["links"] = out
    return schema
