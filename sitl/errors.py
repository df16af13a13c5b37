"""The error family of `sitl`: every error the simulator raises on purpose.

Each error subclasses a builtin too, so that callers who do not know this package can still catch
it (`ValueError` for bad data or a query the data cannot answer, `FloatingPointError` for an
integration that degenerated, `TypeError` for an object of the wrong kind). tests/test_errors.py
checks that no module of `sitl` raises a bare builtin exception.
"""

from __future__ import annotations


class SitlError(Exception):
    """Base of every error this package raises on purpose."""


class SettingsError(SitlError, ValueError):
    """Parameters or settings that fail their validation when built (a plant's parameters, a
    controller's gains and limits, wind, ground contact, battery, clock)."""


class TerrainError(SitlError, ValueError):
    """A terrain that cannot be read, or a height query it cannot answer (outside, nodata)."""


class ModelInputError(SitlError, ValueError):
    """A model (plant, onboard controller, wind) given a state, input or step it cannot use
    (wrong size, NaN, infinite, a non-positive time step)."""


class PlantInputError(ModelInputError):
    """A plant given a state or input it cannot integrate (NaN, infinite, wrong size)."""


class ControllerInputError(ModelInputError):
    """An onboard controller given a state it cannot use (wrong size)."""


class UnknownTargetError(SitlError, TypeError):
    """An onboard controller given a navigation target of a type it does not know."""


class TrimError(SitlError, ValueError):
    """No trim (steady flight condition) of the plant at the asked airspeed and path."""


class IntegrationError(SitlError, FloatingPointError):
    """A plant's state degenerated while integrating (e.g. its attitude quaternion)."""


class UnknownModeError(SitlError, KeyError):
    """A flight mode (by name, or for a behaviour) that this vehicle's mode table lacks."""


class MissionItemError(SitlError, ValueError):
    """A mission item (seq) that the loaded mission does not have."""


class SetpointError(SitlError, ValueError):
    """An offboard setpoint this vehicle cannot use (reported once as a STATUSTEXT)."""


class RequestError(SitlError, ValueError):
    """A peer's request the simulator cannot answer as asked (e.g. a malformed MAVLink FTP
    query); answered with a NAK, never a crash."""


class UsageError(SettingsError):
    """Bad command-line input to `sitl`: one line on stderr, exit status 2."""
