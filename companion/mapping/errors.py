"""Errors of `companion.mapping`: bad point clouds, boundaries and settings.

Each carries the file it is about (or ``None`` for data in memory) and prints as
``path: what is wrong``, the one line the CLI shows before exiting with status 2.
"""

from __future__ import annotations

from companion.errors import CompanionError


class MappingError(CompanionError, ValueError):
    """Base of the mapping errors: bad input data, said in one line naming its source."""

    def __init__(self, source: str | None, message: str) -> None:
        self.source = source
        self.message = message
        super().__init__(f"{source}: {message}" if source else message)


class CloudFileError(MappingError):
    """A point-cloud file that cannot be read (format, truncated, non-numeric, NaN)."""


class EmptyCloudError(MappingError):
    """A cloud without points (or without the points a stage needs, e.g. no ground)."""


class UnitsError(MappingError):
    """Coordinates in the wrong units, e.g. lon/lat degrees read as metres."""


class NoRowsError(MappingError):
    """No vine rows found in the cloud."""


class BoundaryError(MappingError):
    """A parcel boundary file that cannot be read or does not fit the cloud."""


class SurveyLogError(MappingError):
    """A survey log (.tlog) that cannot be read or holds no usable photo."""
