"""The rover command as SET_ACTUATOR_CONTROL_TARGET: the contract's signs and scaling, the
stamp, and what the autopilot side decodes from the bytes."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.control.errors import ControlSettingsError
from companion.control.rover_command import RoverCommand, actuator_control_target
from mission_io.rover4ws import STEER_FULL_SCALE_RAD, WHEEL_FULL_SCALE_RAD_S, Rover4wsCommand

CMD = RoverCommand(0.2, -0.2, (5.0, 6.5, 5.0, 6.5))


def test_steering_is_negated_for_the_contract() -> None:
    """Left turn here (front + left, rear - left) = front right-negative, rear right-positive
    in `mission_io.rover4ws`."""
    c = CMD.to_rover4ws()
    assert (c.delta_front_rad, c.delta_rear_rad) == (-0.2, 0.2)
    assert (c.omega_fl_rad_s, c.omega_fr_rad_s, c.omega_rl_rad_s, c.omega_rr_rad_s) == (
        5.0, 6.5, 5.0, 6.5)
    assert RoverCommand.from_rover4ws(c) == CMD


def test_message_fields() -> None:
    msg = actuator_control_target(CMD, 123_456_789, target_system=1, target_component=1)
    assert msg.get_type() == "SET_ACTUATOR_CONTROL_TARGET"
    assert (msg.time_usec, msg.group_mlx, msg.target_system, msg.target_component) == (
        123_456_789, 0, 1, 1)
    assert msg.controls == pytest.approx([
        -0.2 / STEER_FULL_SCALE_RAD, 0.2 / STEER_FULL_SCALE_RAD, 5.0 / WHEEL_FULL_SCALE_RAD_S,
        6.5 / WHEEL_FULL_SCALE_RAD_S, 5.0 / WHEEL_FULL_SCALE_RAD_S,
        6.5 / WHEEL_FULL_SCALE_RAD_S, 0.0, 0.0])


def test_the_bytes_decode_to_the_command() -> None:
    """Packed and parsed as the autopilot does, decoded by the contract: the same command
    (to float32 rounding)."""
    link = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    data = actuator_control_target(CMD, 2**40 + 7, 1, 1).pack(link)
    parsed = mavlink.MAVLink(None).parse_char(data)
    assert parsed is not None and parsed.time_usec == 2**40 + 7
    back = RoverCommand.from_rover4ws(Rover4wsCommand.from_controls(parsed.controls))
    assert back.delta_front_rad == pytest.approx(0.2, abs=1e-6)
    assert back.delta_rear_rad == pytest.approx(-0.2, abs=1e-6)
    assert back.wheel_speeds_rad_s == pytest.approx(CMD.wheel_speeds_rad_s, abs=1e-5)


def test_beyond_full_scale_is_clipped() -> None:
    msg = actuator_control_target(RoverCommand(1.0, -1.0, (9.0, -9.0, 0.0, 0.0)), 0)
    assert msg.controls[:4] == [-1.0, 1.0, 1.0, -1.0]


@pytest.mark.parametrize("time_usec", [-1, 2**64, 1.5, True])
def test_bad_stamps_are_refused(time_usec: object) -> None:
    with pytest.raises(ControlSettingsError, match="time_usec"):
        actuator_control_target(CMD, time_usec)  # type: ignore[arg-type]


def test_non_finite_commands_are_refused() -> None:
    with pytest.raises(ControlSettingsError, match="non-finite"):
        actuator_control_target(RoverCommand(math.nan, 0.0, (0.0,) * 4), 1)
