"""How well a lighting renders a stroke: the one residual computation of ibrush.

:func:`stroke_residual` is used by the solver (on the rows it fitted) and by the web app (on what
the page shows), so the two report the same numbers for the same radiance.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class StrokeResult:
    """How well the solved lighting renders one stroke (linear HDR RGB radiance).

    ``target``: the painted colour ``(3,)``; ``rendered``: the brush-weighted mean radiance over
    the stroke's reachable vertices ``(3,)``; ``rms``: root-mean-square error per channel over
    those vertices ``(3,)``; ``relative``: ``|rms| / |target|`` (0 = matched); ``status``:
    ``"ok"``, ``"partial"`` (some vertices unreachable), ``"unreachable"`` (none reachable: the
    stroke has no effect), or ``"disabled"``/``"empty"``.
    """

    id: str
    brush: str
    target: np.ndarray
    rendered: np.ndarray
    rms: np.ndarray
    relative: float
    n_vertices: int
    n_reachable: int
    status: str
    lobe: int | None = None  # index of the L-SRBF the stroke added (specular strokes)

    def to_dict(self) -> dict:
        return {"id": self.id, "brush": self.brush, "target": self.target.tolist(),
                "rendered": self.rendered.tolist(), "rms": self.rms.tolist(), "relative": float(self.relative),
                "n_vertices": self.n_vertices, "n_reachable": self.n_reachable, "status": self.status,
                "lobe": self.lobe}


def stroke_residual(target, weights, radiance, reach=None) -> tuple[np.ndarray, np.ndarray, float, int, str]:
    """Residual of one stroke from the radiance of its vertices.

    ``target (3,)`` painted HDR colour, ``weights (m,)`` brush weights, ``radiance (m, 3)`` what
    the lighting renders at the stroke's vertices from the stroke's own camera, ``reach (m,)`` bool
    (vertices that can be lit at all; default all). Returns ``(rendered (3,), rms (3,), relative,
    n_reachable, status)``: brush-weighted mean and RMS error per channel over the reachable
    vertices, ``relative = |rms| / |target|`` (``|rms|`` for a black target), status ``"ok"``,
    ``"partial"`` or ``"unreachable"`` (then rendered 0, rms = target, relative 1).
    """
    b = np.asarray(target, np.float64)
    w = np.asarray(weights, np.float64)
    reach = np.ones(len(w), bool) if reach is None else np.asarray(reach, bool)
    n_reach = int(reach.sum())
    wr = w[reach]
    if n_reach == 0 or wr.sum() <= 0:
        return np.zeros(3), b.copy(), 1.0, 0, "unreachable"
    I = np.asarray(radiance, np.float64)[reach]
    sw = wr.sum()
    rendered = (wr[:, None] * I).sum(0) / sw
    rms = np.sqrt(np.maximum((wr[:, None] * (I - b) ** 2).sum(0) / sw, 0.0))
    nb = float(np.linalg.norm(b))
    rel = float(np.linalg.norm(rms) / max(nb, 1e-12)) if nb > 0 else float(np.linalg.norm(rms))
    return rendered, rms, rel, n_reach, "ok" if n_reach == len(w) else "partial"


def result(stroke, radiance, reach, lobe=None) -> StrokeResult:
    """:class:`StrokeResult` of ``stroke`` for the radiance ``(m, 3)`` of its vertices (see
    :func:`stroke_residual`)."""
    rendered, rms, rel, n_reach, status = stroke_residual(stroke.color, stroke.weights, radiance, reach)
    return StrokeResult(stroke.id, stroke.brush, np.asarray(stroke.color, np.float64).copy(), rendered, rms, rel,
                        stroke.n_vertices, n_reach, status, lobe)


def inactive(stroke) -> StrokeResult:
    """The result of a disabled or empty stroke (nothing fitted)."""
    z = np.zeros(3)
    return StrokeResult(stroke.id, stroke.brush, np.asarray(stroke.color, np.float64).copy(), z, z, float("nan"),
                        stroke.n_vertices, 0, "disabled" if not stroke.enabled else "empty")


def reach_warning(r: StrokeResult) -> str | None:
    """The solve's warning for a stroke the lighting cannot (fully) reach, ``None`` for the others."""
    if r.status == "unreachable":
        return (f"stroke '{r.id}': none of its {r.n_vertices} vertices can be lit from its view "
                "(back-facing or fully occluded); it has no effect")
    if r.status == "partial":
        return (f"stroke '{r.id}': {r.n_vertices - r.n_reachable} of {r.n_vertices} vertices are "
                "back-facing or fully occluded from its view and cannot be lit")
    return None
