"""One state of a design session: what its history holds, entry by entry.

A :class:`State` is immutable and shares its strokes and lightings with the states around it (strokes are
immutable, lightings are copied on entry to a session), so a history of hundreds of states is small.
:class:`ibrush.session.model.Session` keeps the working state and its history of these; the file formats
(:mod:`ibrush.session.files`) write and read them.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from ..core.tonemap import ToneMap
from ..lighting.model import Lighting


@dataclass(frozen=True)
class State:
    """One history entry: the strokes (in order), the lighting, the base lighting (``None``: the
    uniform grid, see :mod:`ibrush.session.model`), the tone map, front-end fields ``extra`` (a tuple of
    ``(key, JSON value)`` pairs), the label of the edit that made it and the solver that solves its
    strokes (:data:`ibrush.solver.registry.SOLVERS`: ``"paper"`` or ``"multiscale"``; choosing one is an
    edit like any other, so it is undone, saved and reopened with the state). ``held``: the lighting was
    set by turning it (a rotation, paper §4.4) and is the state's as it is, not re-derived from the
    strokes (their fit does not determine the lights no stroke sees, so a solve would give another
    lighting); the next edit of the strokes solves it again. ``ibrush solve SESSION`` keeps a held
    lighting, so it derives what the page shows (issue 23)."""

    strokes: tuple
    lighting: Lighting
    label: str = ""
    base: Lighting | None = None
    tonemap: ToneMap = field(default_factory=ToneMap)
    extra: tuple = ()
    solver: str = "paper"
    held: bool = False


def same_state(a: State, b: State) -> bool:
    """Whether two states hold the same objects (labels aside): what a session's ``dirty`` compares."""
    return (len(a.strokes) == len(b.strokes) and all(x is y for x, y in zip(a.strokes, b.strokes))
            and a.lighting is b.lighting and a.base is b.base and a.tonemap == b.tonemap and a.extra == b.extra
            and a.solver == b.solver and a.held == b.held)


def extra_items(d) -> tuple:
    """A dict of front-end fields as a :attr:`State.extra` (sorted ``(key, value)`` pairs)."""
    return tuple(sorted((str(k), v) for k, v in (d or {}).items()))
