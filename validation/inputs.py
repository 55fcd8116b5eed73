"""What ``ibrush validate SCENE --lighting SPEC`` validates, from its ``SPEC``.

``SPEC`` is one of:

* nothing: the scene's default lighting preset;
* a preset name (``ibrush.lighting.preset_names()``);
* a lighting file (``.json``, format ``ibrush-lighting``);
* an env-map image (``.exr`` / ``.hdr``, lat-long in Mitsuba's convention, aspect 2:1, finite
  and non-negative): projected onto the L-SRBFs (:func:`validation.reference.lighting_from_envmap`),
  the projection is what PRT and the reference both render; the original map gets its own
  reference so the report shows what the projection loses;
* a session (a session folder, or a session ``.json`` file): its lighting, strokes, view and
  tone map; the session's mesh hash must match the scene.

Bad input raises :class:`ibrush.errors.IbrushError` (the CLI prints it and exits with code 2).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from ibrush.errors import IbrushError

ENV_SUFFIXES = (".exr", ".hdr", ".pic", ".rgbe")


@dataclass
class Inputs:
    lighting: object
    source: str
    kind: str  # "preset" | "lighting" | "envmap" | "session"
    env_image: object = None
    env_fit_error: dict | None = None
    strokes: list = field(default_factory=list)
    tonemap: object = None
    camera: object = None


def resolve(scene, spec=None, count: int = 162) -> Inputs:
    """The lighting (and, for sessions, strokes, camera, tone map) named by ``spec``."""
    from ibrush.lighting import Lighting, preset, preset_names

    if spec is None:
        return Inputs(preset(scene.default_lighting, count), f"preset:{scene.default_lighting}", "preset")
    spec = str(spec)
    if spec in preset_names():
        return Inputs(preset(spec, count), f"preset:{spec}", "preset")
    p = Path(spec)
    if not p.exists():
        raise IbrushError(f"no such lighting preset, lighting file, env map or session (presets: "
                          f"{', '.join(preset_names())})", file=spec, field="--lighting")
    if p.is_dir():
        return _session(scene, p)
    suffix = p.suffix.lower()
    if suffix in ENV_SUFFIXES:
        from .reference import lighting_from_envmap, read_envmap

        img = read_envmap(p)
        L, err = lighting_from_envmap(img, count, name=p.stem)
        return Inputs(L, str(p), "envmap", env_image=img, env_fit_error=err)
    if suffix == ".json":
        try:
            d = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise IbrushError(f"malformed JSON ({exc})", file=p) from None
        fmt = d.get("format") if isinstance(d, dict) else None
        if fmt == "ibrush-lighting":
            return Inputs(Lighting.from_dict(d, file=p), str(p), "lighting")
        return _session(scene, p)
    raise IbrushError(f"unsupported lighting input '{p.suffix}' (a preset, a lighting .json, an .exr/.hdr env map "
                      "or a session)", file=p, field="--lighting")


def _session(scene, path: Path) -> Inputs:
    """A saved session (:meth:`ibrush.session.Session.load`, which checks the mesh hash): its
    current lighting, strokes, camera and tone map."""
    from ibrush.session import Session

    sess = Session.load(path, scene)
    return Inputs(sess.lighting, str(path), "session", strokes=list(sess.strokes), tonemap=sess.tonemap,
                  camera=sess.camera)
