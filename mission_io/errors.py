"""The error family of `mission_io`: every error it raises for bad input or a failed exchange.

Each error subclasses a builtin so that callers who do not know this package can still catch it
(`ValueError` for bad data, `ConnectionError` for the link, `TimeoutError` for deadlines).
"""

from __future__ import annotations


class MissionIoError(Exception):
    """Base of every error this package raises on purpose."""


class MissionFileError(MissionIoError, ValueError):
    """A mission file that cannot be read; says where (`path:line: message`)."""

    def __init__(self, path: str, line: int | None, message: str) -> None:
        self.path = path
        self.line = line
        self.message = message
        where = f"{path}:{line}" if line is not None else path
        super().__init__(f"{where}: {message}")


class MissionValidationError(MissionIoError, ValueError):
    """A mission whose items break a rule (seq names the item)."""

    def __init__(self, seq: int | None, message: str) -> None:
        self.seq = seq
        self.message = message
        where = f"item {seq}: " if seq is not None else ""
        super().__init__(f"{where}{message}")


class GeoError(MissionIoError, ValueError):
    """A position a geodetic helper cannot use (non-finite, out of range, the antipode)."""


class LinkError(MissionIoError, ConnectionError):
    """A MAVLink endpoint that cannot be opened, or a bad connection string."""


class SigningKeyError(MissionIoError, ValueError):
    """A MAVLink 2 signing key file that cannot be read or holds no key (says which file)."""


class LinkTimeoutError(LinkError, TimeoutError):
    """A wait on a MAVLink link (e.g. for a HEARTBEAT) that ran past its deadline."""


class ProtocolError(MissionIoError, RuntimeError):
    """A MAVLink exchange (mission transfer, command) that ended in failure.

    `result` is the MAV_MISSION_RESULT / MAV_RESULT name, or e.g. ``"TIMEOUT"``.
    """

    def __init__(self, result: str, message: str) -> None:
        self.result = result
        super().__init__(f"{result}: {message}")


class CommandArgumentError(MissionIoError, ValueError):
    """A command (or its timing) that cannot be sent as built: a parameter past float32's
    range, x/y not an int32, an id out of range."""


class CommandError(ProtocolError):
    """A command whose final answer was not MAV_RESULT_ACCEPTED.

    `result` is the MAV_RESULT name (``"MAV_RESULT_DENIED"``, ...) or ``"TIMEOUT"``; `command`
    the MAV_CMD id; `result_param2` the ACK's command-specific detail.
    """

    def __init__(self, result: str, message: str, command: int, result_param2: int = 0) -> None:
        self.command = command
        self.result_param2 = result_param2
        super().__init__(result, message)


class CommandTimeoutError(CommandError, TimeoutError):
    """A command that got no final COMMAND_ACK in time (result ``"TIMEOUT"``)."""


class TerrainError(MissionIoError, ValueError):
    """A terrain query that cannot be answered: outside the DEM, or on a nodata cell."""


class SurveyError(MissionIoError, ValueError):
    """Survey planning input that cannot give a flyable survey (says which input and why)."""
