"""The one exception type ibrush raises for bad input, and how the CLI reports it."""
from __future__ import annotations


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
