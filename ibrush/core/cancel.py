"""Cancellable work: a deadline for one piece of work, and the process's shutdown.

Long loops call :func:`checkpoint` between chunks of work (the brush's cover loop, the ray-cast chunk
loop, the key-light search); it raises :class:`Cancelled` when the work's deadline has passed or the
process is shutting down, and costs a clock read otherwise. The deadline is per thread of work (a
:mod:`contextvars` variable, so a worker thread's copy of the context carries it and no other thread
sees it): ``with deadline(30, "painting a stroke"): ...``. :func:`shutdown` (the web server calls it on
SIGTERM / SIGINT) makes every :func:`checkpoint` of every thread raise from then on.

What is stopped this way changes nothing: :class:`Cancelled` is an
:class:`~ibrush.core.errors.IbrushError` raised before the result is committed, so the callers'
usual rollback applies (the web app answers 503 with ``Retry-After``, the session as it was).
"""
from __future__ import annotations

import contextlib
import contextvars
import threading
import time
from dataclasses import dataclass

from .errors import IbrushError

_shutting_down = threading.Event()


class Cancelled(IbrushError):
    """Work stopped at a :func:`checkpoint`: past its deadline (``seconds`` is the limit) or the
    process is shutting down (``seconds`` is ``None``)."""

    def __init__(self, message: str, *, seconds: float | None = None):
        super().__init__(message)
        self.seconds = seconds


@dataclass(frozen=True)
class Deadline:
    """``what`` must be done by ``end`` (:func:`time.monotonic`), ``seconds`` after it started."""

    end: float
    seconds: float
    what: str


_current: contextvars.ContextVar[Deadline | None] = contextvars.ContextVar("ibrush_deadline", default=None)


@contextlib.contextmanager
def deadline(seconds: float | None, what: str = "this action"):
    """Within the block, :func:`checkpoint` raises :class:`Cancelled` once ``seconds`` have passed
    (``None``: no deadline; a deadline already in force that ends sooner stays)."""
    if seconds is None:
        yield None
        return
    d = Deadline(time.monotonic() + float(seconds), float(seconds), what)
    outer = _current.get()
    token = _current.set(d if outer is None or d.end < outer.end else outer)
    try:
        yield d
    finally:
        _current.reset(token)


def checkpoint() -> None:
    """Raise :class:`Cancelled` if the process is shutting down or this work's deadline has passed."""
    if _shutting_down.is_set():
        raise Cancelled("the server is shutting down; the action was stopped before it changed anything")
    d = _current.get()
    if d is not None and time.monotonic() > d.end:
        raise Cancelled(f"{d.what} took longer than the {d.seconds:g} s an action may take, and was stopped "
                        "before it changed anything", seconds=d.seconds)


def remaining() -> float | None:
    """Seconds left before this work's deadline (``None``: none set)."""
    d = _current.get()
    return None if d is None else d.end - time.monotonic()


def shutdown() -> None:
    """From now on every :func:`checkpoint` raises (the process is stopping)."""
    _shutting_down.set()


def shutting_down() -> bool:
    return _shutting_down.is_set()


def reset_shutdown() -> None:
    """Undo :func:`shutdown` (a process that serves again, e.g. the tests' in-process apps)."""
    _shutting_down.clear()
