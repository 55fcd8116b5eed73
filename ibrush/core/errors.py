"""The one exception type ibrush raises for bad input, and how the CLI reports it."""
from __future__ import annotations

import errno
import json
import tomllib
from pathlib import Path


class IbrushError(Exception):
    """A user-facing error: one clear sentence, naming the file and the field where known.

    The CLI prints ``error: <message>`` and exits with code 2; the web app returns the
    message to the page. Never raised for programming errors.
    """

    def __init__(self, message: str, *, file: str | None = None, field: str | None = None):
        self.file = str(file) if file is not None else None
        self.field = field
        prefix = ""
        if self.file and self.field:
            prefix = f"{self.file}: field '{self.field}': "
        elif self.file:
            prefix = f"{self.file}: "
        elif self.field:
            prefix = f"field '{self.field}': "
        super().__init__(prefix + message)
        self.message = prefix + message


class SaveError(IbrushError):
    """A write that failed (the disk full, a quota, a read-only folder): nothing of it is left on
    disk, what was there before is intact, and the change it was to save was undone (the web app
    answers 507 when ``full``, else 503). ``full``: the disk or quota is full (ENOSPC / EDQUOT)."""

    def __init__(self, exc: OSError, what: str = "the session"):
        self.full = getattr(exc, "errno", None) in (errno.ENOSPC, errno.EDQUOT)
        why = "the disk is full" if self.full else (getattr(exc, "strerror", None) or type(exc).__name__).lower()
        self.why = why
        super().__init__(f"{what} could not be saved ({why}), so the change was undone: the session is as it "
                         f"was last saved{'; free some disk space and try again' if self.full else ''}")


def read_user_text(path, kind: str) -> str:
    """The text of a user-given file (UTF-8); a missing or unreadable file is an
    :class:`IbrushError` naming it: ``"<kind> file does not exist"`` / ``"could not read the <kind> file"``."""
    try:
        return Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise IbrushError(f"{kind} file does not exist", file=path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise IbrushError(f"could not read the {kind} file ({exc})", file=path) from None


def read_user_json(path, kind: str):
    """:func:`read_user_text` parsed as JSON (malformed JSON is an :class:`IbrushError`)."""
    try:
        return json.loads(read_user_text(path, kind))
    except json.JSONDecodeError as exc:
        raise IbrushError(f"malformed JSON ({exc})", file=path) from None


def read_user_toml(path, kind: str) -> dict:
    """:func:`read_user_text` parsed as TOML (malformed TOML is an :class:`IbrushError`)."""
    try:
        return tomllib.loads(read_user_text(path, kind))
    except tomllib.TOMLDecodeError as exc:
        raise IbrushError(f"malformed TOML ({exc})", file=path) from None


def check_format(d, fmt: str, version, kind: str, file=None) -> None:
    """Check the ``format`` / ``version`` header of an ibrush JSON file (lighting, session, ...).

    ``version`` is the one version this ibrush reads, or a tuple of the versions it reads."""
    if not isinstance(d, dict) or d.get("format") != fmt:
        raise IbrushError(f"not an ibrush {kind} file (expected format '{fmt}')", file=file, field="format")
    versions = tuple(version) if isinstance(version, (tuple, list)) else (version,)
    v = d.get("version")
    if isinstance(v, bool) or v not in versions:
        reads = " or ".join(str(x) for x in versions)
        raise IbrushError(f"unknown {kind} version {v!r} (this ibrush reads {reads})",
                          file=file, field="version")
