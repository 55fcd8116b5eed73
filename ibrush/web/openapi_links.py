"""OpenAPI links (``/openapi.json``): which response values feed which operations, so a
stateful tester (schemathesis) paints a stroke and then extends, moves, recolours and deletes
*that* stroke instead of guessing ids. Added to the generated schema by :func:`add_links`."""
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


def add_links(schema: dict) -> dict:
    """``schema`` (a FastAPI OpenAPI dict) with :data:`LINKS` on the producers' 200 responses."""
    paths = schema.get("paths", {})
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
