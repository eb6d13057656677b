"""Exceptions that name the file and the field at fault."""

from __future__ import annotations


class NlosError(Exception):
    """Base class of the package's own errors (the CLI prints them as one line)."""


class CaptureError(NlosError, ValueError):
    """Invalid capture data: a file or field that is missing, malformed or inconsistent.

    Parameters
    ----------
    message : str
        What is wrong and what was expected.
    file : str or os.PathLike, optional
        The file the data came from.
    field : str, optional
        The field (dataset, attribute or argument) at fault.
    """

    def __init__(self, message: str, *, file=None, field: str | None = None):
        self.file = None if file is None else str(file)
        self.field = field
        self.message = message
        parts = []
        if self.file:
            parts.append(self.file)
        if field:
            parts.append(f"field '{field}'")
        prefix = ": ".join(parts)
        super().__init__(f"{prefix}: {message}" if prefix else message)
