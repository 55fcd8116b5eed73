"""OpenAPI links (``/openapi.json``): which response values feed which operations, so a
stateful tester (schemathesis) paints a stroke and then extends, moves, recolours and deletes
*that* stroke instead of guessing ids. Added to the generated schema by :func:`add_links`, which
also declares the binary downloads as what they are (:data:`BINARY`: their media type, a binary
string, not FastAPI's default JSON)."""
from __future__ import annotations

SESSION = "/api/sessions/{sid}"
STROKE = SESSION + "/strokes/{stroke_id}"

#: (path, method) of the producing operation -> {link name: (method, path, parameters)}
LINKS = {
    ("/api/sessions", "post"): {
        "GetSession": ("get", SESSION, {"sid": "$response.body#/id"}),
    },
    (SESSION + "/strokes", "post"): {
        "ExtendStroke": ("post", STROKE + "/points", {"sid": "$request.path.sid", "stroke_id": "$response.body#/stroke/id"}),
        "RecolorStroke": ("patch", STROKE, {"sid": "$request.path.sid", "stroke_id": "$response.body#/stroke/id"}),
        "MoveStroke": ("post", STROKE + "/move", {"sid": "$request.path.sid", "stroke_id": "$response.body#/stroke/id"}),
        "DeleteStroke": ("delete", STROKE, {"sid": "$request.path.sid", "stroke_id": "$response.body#/stroke/id"}),
    },
}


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


def add_links(schema: dict) -> dict:
    """``schema`` (a FastAPI OpenAPI dict) with :data:`LINKS` on the producers' 200 responses and
    the :data:`BINARY` responses declared as such."""
    paths = schema.get("paths", {})
    for path, media in BINARY.items():
        op = paths.get(path, {}).get("get")
        if op is not None:
            ok = op.setdefault("responses", {}).setdefault("200", {"description": "OK"})
            ok["content"] = {media: {"schema": {"type": "string", "format": "binary"}}}
    for (path, method), links in LINKS.items():
        op = paths.get(path, {}).get(method)
        if op is None:
            continue
        out = {}
        for name, (tm, tp, params) in links.items():
            target = paths.get(tp, {}).get(tm)
            if target is None or "operationId" not in target:
                continue
            out[name] = {"operationId": target["operationId"], "parameters": dict(params)}
        op.setdefault("responses", {}).setdefault("200", {"description": "OK"})["links"] = out
    return schema
