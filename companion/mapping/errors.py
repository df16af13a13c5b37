"""Errors of `companion.mapping`: bad point clouds, boundaries and settings.

Each carries the file it is about (or ``None`` for data in memory) and prints as
``path: what is wrong``, the one line the CLI shows before exiting with status 2. Apart:
`SchedulerError`, a Dask cluster that is not there (status 1).
"""

from __future__ import annotations

from companion.errors import CompanionError


class MappingError(CompanionError, ValueError):
    """Base of the mapping errors: bad input data, said in one line naming its source."""

    def __init__(self, source: str | None, message: str) -> None:
        self.source = source
        self.message = message
        super().__init__(f"{source}: {message}" if source else message)

    def __reduce__(self) -> tuple[type[MappingError], tuple[str | None, str]]:
        # raised in a Dask task and re-raised where the build runs: pickled by its parts
        return (type(self), (self.source, self.message))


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
class SchedulerError(CompanionError, ConnectionError):
    """The Dask scheduler of a tiled build is unreachable or has too few workers: not bad
    input (the CLI exits 1, not 2), the cluster is not there."""

    def __init__(self, address: str, message: str) -> None:
        self.address = address
        self.message = message
        super().__init__(f"scheduler {address}: {message}")

    def __reduce__(self) -> tuple[type[SchedulerError], tuple[str, str]]:
        return (type(self), (self.address, self.message))
