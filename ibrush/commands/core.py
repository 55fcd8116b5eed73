"""``ibrush precompute | render | info`` (``demo``: :mod:`ibrush.commands.demo`)."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np


def _scene(spec):
    from ..geometry.scene import load_scene

    return load_scene(spec)


def cmd_precompute(args):
    from ..engine.pipeline import engine_for

    sc = _scene(args.scene)
    t0 = time.perf_counter()
    eng = engine_for(sc)
    vis = eng.visibility
    if vis.note:
        print(f"warning: {vis.note}", file=sys.stderr)
    state = "loaded from cache" if vis.from_cache else f"computed in {vis.seconds:.2f} s"
    print(f"{sc.name}: {sc.n_vertices} vertices, visibility 6x{vis.resolution}x{vis.resolution} {state}; "
          f"engine ready in {time.perf_counter() - t0:.2f} s")
    return 0


def cmd_render(args):
    from ..core.tonemap import ToneMap
    from ..engine.pipeline import render_prt, write_image
    from ..lighting.model import load_lighting

    sc = _scene(args.scene)
    out = Path(args.out)
    if out.suffix.lower() not in (".png", ".exr"):
        from ..core.errors import IbrushError

        raise IbrushError(f"unsupported output type '{out.suffix}' (use .png or .exr)", field="--out")
    L = load_lighting(args.lighting or sc.default_lighting, args.l_srbfs)
    r = render_prt(sc, L)
    write_image(out, r, sc, ToneMap(key=args.key))
    print(f"wrote {out}")
    return 0


def _edge_counts(faces) -> dict:
    """Boundary edges (one face) and non-manifold edges (three or more faces) of a mesh."""
    e = np.sort(np.asarray(faces, np.int64)[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, count = np.unique(e[:, 0] * (int(e.max()) + 1) + e[:, 1], return_counts=True)
    return {"boundary_edges": int((count == 1).sum()), "non_manifold_edges": int((count > 2).sum())}


def cmd_info(args):
    import trimesh

    from ..engine.visibility import cache_state

    sc = _scene(args.scene)
    tm = trimesh.Trimesh(sc.vertices, sc.faces, process=False)
    info = {
        "scene": sc.name, "source": sc.source, "vertices": sc.n_vertices, "faces": int(len(sc.faces)),
        "components": int(len(tm.split(only_watertight=False))) if len(sc.faces) < 400_000 else None,
        "watertight": bool(tm.is_watertight), **_edge_counts(sc.faces),
        "parts": [{"name": p.name, "vertices": p.vertex_count, "material": p.bsdf.get("type")} for p in sc.parts],
        "bbox_min": sc.vertices.min(0).round(5).tolist(), "bbox_max": sc.vertices.max(0).round(5).tolist(),
        "camera": sc.camera.to_dict(),
        "visibility_cache": cache_state(sc, int(sc.settings.get("visibility_resolution", 32))),
        "mesh_hash": sc.mesh_hash, "preparation": sc.report,
    }
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        for k, v in info.items():
            print(f"{k:>17}: {v}")
    return 0


def register(sub):
    p = sub.add_parser("precompute", help="compute and cache the visibility of a scene")
    p.add_argument("scene", help="scene .toml, mesh file, or built-in scene name")
    p.set_defaults(func=cmd_precompute)

    p = sub.add_parser("render", help="render the PRT image of a scene under a lighting")
    p.add_argument("scene")
    p.add_argument("--lighting", help="preset name or lighting .json (default: the scene's)")
    p.add_argument("--l-srbfs", type=int, default=162, choices=(162, 642, 2562), help="L-SRBFs of a preset")
    p.add_argument("--key", type=float, default=2.0, help="tone-map key value a (paper eq. 15)")
    p.add_argument("--out", required=True, help="image.png (tone-mapped) or image.exr (linear HDR)")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("info", help="vertex count, components, watertightness, cache state")
    p.add_argument("scene")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_info)
