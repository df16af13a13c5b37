"""Errors of `companion.report`: a metrics file or a picture that cannot be used.

Each prints as ``source: what is wrong``, the one line the CLI shows before exiting with 2."""

from __future__ import annotations

from companion.errors import CompanionError


class ReportError(CompanionError, ValueError):
    """Base of the report errors, naming the file (or None for data in memory)."""

    def __init__(self, source: str | None, message: str) -> None:
        self.source = source
        self.message = message
        super().__init__(f"{source}: {message}" if source else message)


class MetricsError(ReportError):
    """A metrics.json that does not have the documented shape."""


class PictureError(ReportError):
    """A picture a phase names that is missing or not a PNG."""
