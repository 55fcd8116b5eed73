"""On-disk cache folder and atomic file writes.

The cache lives in ``$IBRUSH_CACHE`` or ``~/.cache/ibrush``. Every write in ibrush goes through
:func:`atomic_write` (write a temporary file in the same folder, fsync, ``os.replace``), so a crash
never leaves a half-written output.
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path


def cache_dir(*sub: str) -> Path:
    root = Path(os.environ.get("IBRUSH_CACHE", Path.home() / ".cache" / "ibrush"))
    p = root.joinpath(*sub)
    p.mkdir(parents=True, exist_ok=True)
    return p


@contextlib.contextmanager
def atomic_path(path, suffix: str | None = None):
    """Yield a temporary path next to ``path``; on success it replaces ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write(path, data: bytes | str) -> None:
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data.encode() if isinstance(data, str) else data)
