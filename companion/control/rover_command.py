"""The rover controller's command, and its SET_ACTUATOR_CONTROL_TARGET message.

The controller counts steering positive to the left (`companion.control.rover_geometry`); the
actuator contract (`mission_io.rover4ws`) counts it positive to the right, both axles, and
takes wheel speeds in rad/s (fl, fr, rl, rr, + forward), normalised by its full scales (23 deg,
8 rad/s) and clipped to [-1, 1]. The message is stamped with the `time_usec` of the state it
answers (a lockstep SITL takes it as that state's answer; architecture.md, "Time and
lockstep").
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.control.errors import ControlSettingsError
from companion.control.rover_geometry import Quad
from mission_io.rover4ws import Rover4wsCommand

#: SET_ACTUATOR_CONTROL_TARGET.time_usec is a uint64
_UINT64_MAX = 2**64 - 1


class RoverCommand(NamedTuple):
    """Axle angles (rad, + left) and wheel speeds (rad/s, fl, fr, rl, rr, + forward)."""

    delta_front_rad: float
    delta_rear_rad: float
    wheel_speeds_rad_s: Quad

    def to_rover4ws(self) -> Rover4wsCommand:
        """The contract's command: steering negated (+ right there)."""
        fl, fr, rl, rr = self.wheel_speeds_rad_s
        return Rover4wsCommand(-self.delta_front_rad, -self.delta_rear_rad, fl, fr, rl, rr)

    @classmethod
    def from_rover4ws(cls, command: Rover4wsCommand) -> RoverCommand:
        return cls(-command.delta_front_rad, -command.delta_rear_rad,
                   (command.omega_fl_rad_s, command.omega_fr_rad_s, command.omega_rl_rad_s,
                    command.omega_rr_rad_s))


def actuator_control_target(command: RoverCommand, time_usec: int, target_system: int = 0,
                            target_component: int = 0) -> Any:
    """SET_ACTUATOR_CONTROL_TARGET (common.xml, id 139), group_mlx 0, controls per
    `mission_io.rover4ws`, stamped `time_usec`. A pure function; a non-finite value or a
    time outside uint64 is a `ControlSettingsError` (the contract would read NaN as 0)."""
    if isinstance(time_usec, bool) or not isinstance(time_usec, int) or not (
            0 <= time_usec <= _UINT64_MAX):
        raise ControlSettingsError(f"actuator_control_target: time_usec must be an int in "
                                   f"[0, 2^64), got {time_usec!r}")
    values = (command.delta_front_rad, command.delta_rear_rad, *command.wheel_speeds_rad_s)
    if not all(math.isfinite(v) for v in values):
        raise ControlSettingsError(f"actuator_control_target: non-finite command {command!r}")
    controls = command.to_rover4ws().to_controls()
    return mavlink.MAVLink_set_actuator_control_target_message(
        time_usec, 0, target_system, target_component, controls)
