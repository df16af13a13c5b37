"""The MPC's output as MAVLink: what goes on the wire, read back by pymavlink, by the actuator
contract and by the SITL's own setpoint parser."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.control import ControlSettingsError, CopterCommand
from companion.control.copter_setpoints import (
    IGNORE_BODY_RATES,
    AttitudeTargetSettings,
    ThrustMeaning,
    actuator_control_target,
    attitude_target,
    quaternion_from_euler,
    thrust_field,
)
from mission_io import quadrotor as contract
from sitl.autopilot.offboard import attitude_target as sitl_attitude_target
from sitl.onboard.targets import AttitudeTarget


def _command(**change: float) -> CopterCommand:
    values = {"thrust_n": 21.0, "roll_torque_nm": 1.2, "pitch_torque_nm": -0.7,
              "yaw_torque_nm": 0.2, "roll_rad": 0.05, "pitch_rad": -0.12, "yaw_rad": 2.9,
              "roll_rate_rad_s": 0.1, "pitch_rate_rad_s": -0.2, "yaw_rate_rad_s": 0.4,
              "climb_rate_m_s": 0.75}
    values.update(change)
    return CopterCommand(**values)


def _wire(msg: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
    """Packed as MAVLink 2 (the companion as 1/191) and parsed back."""
    link = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    data = msg.pack(link)
    parsed = mavlink.MAVLink(None).parse_buffer(data)
    assert parsed is not None and len(parsed) == 1
    return parsed[0]


def test_actuator_control_target_is_the_contract_normalisation() -> None:
    cmd = _command()
    msg = _wire(actuator_control_target(cmd, 123_456_789, 1, 1))
    assert msg.get_type() == "SET_ACTUATOR_CONTROL_TARGET"
    assert (msg.time_usec, msg.group_mlx, msg.target_system) == (123_456_789, 0, 1)
    controls = list(msg.controls)
    assert controls[0] == pytest.approx(1.2 / contract.ROLL_PITCH_TORQUE_FULL_SCALE_NM)
    assert controls[3] == pytest.approx(21.0 / contract.THRUST_FULL_SCALE_N)
    assert controls[4:] == [0.0] * 4
    back = contract.QuadrotorCommand.from_controls(controls)
    np.testing.assert_allclose([back.roll_torque_nm, back.pitch_torque_nm, back.yaw_torque_nm,
                                back.thrust_n], cmd.inputs[[1, 2, 3, 0]], rtol=1e-6)


def test_actuator_controls_are_clipped_to_their_ranges() -> None:
    msg = _wire(actuator_control_target(_command(roll_torque_nm=99.0, thrust_n=-3.0), 0, 1, 1))
    assert msg.controls[0] == 1.0 and msg.controls[3] == 0.0


def test_quaternion_is_the_zyx_euler_rotation() -> None:
    roll, pitch, yaw = 0.3, -0.2, 2.5
    w, x, y, z = quaternion_from_euler(roll, pitch, yaw)
    assert w * w + x * x + y * y + z * z == pytest.approx(1.0)
    rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                    [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                    [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch),
                              math.sin(pitch), math.cos(yaw), math.sin(yaw))
    expected = np.array([[cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
                         [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
                         [-sp, sr * cp, cr * cp]])  # B&M 2012 Eq. 2.4-2.5, body -> NED
    np.testing.assert_allclose(rot, expected, atol=1e-12)


def test_attitude_target_normalised_thrust_with_rates() -> None:
    cmd = _command()
    msg = _wire(attitude_target(cmd, 42_000, 1, 1))
    assert msg.get_type() == "SET_ATTITUDE_TARGET"
    assert msg.type_mask == 0  # attitude, all three rates, thrust: valid for both flavours
    assert msg.time_boot_ms == 42_000
    np.testing.assert_allclose(msg.q, quaternion_from_euler(0.05, -0.12, 2.9), atol=1e-7)
    assert (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate) == pytest.approx(
        (0.1, -0.2, 0.4))
    assert msg.thrust == pytest.approx(21.0 / contract.THRUST_FULL_SCALE_N)
    # the SITL reads it as a quaternion, the thrust fraction and the rates
    state = SimpleNamespace(quaternion=(1.0, 0.0, 0.0, 0.0))
    setpoint = sitl_attitude_target(msg, state, 0.5)  # type: ignore[arg-type]
    target = setpoint.target
    assert isinstance(target, AttitudeTarget)
    np.testing.assert_allclose(target.quaternion, msg.q, atol=1e-6)
    assert target.thrust == pytest.approx(msg.thrust)
    assert target.body_rates_rad_s == pytest.approx((0.1, -0.2, 0.4))
    assert setpoint.stamp_us == 42_000_000


def test_attitude_target_without_rates_masks_all_three() -> None:
    """ArduCopter takes all three rates or none (a mixed mask stops GUIDED)."""
    msg = _wire(attitude_target(_command(), 0, 1, 1, AttitudeTargetSettings(body_rates=False)))
    assert msg.type_mask == IGNORE_BODY_RATES == 7
    assert msg.type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE == 0
    assert msg.type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE == 0


@pytest.mark.parametrize(("climb", "expected"), [(0.0, 0.5), (2.5, 1.0), (1.25, 0.75),
                                                 (-1.5, 0.0), (-0.75, 0.25), (9.0, 1.0)])
def test_climb_rate_thrust_is_arducopters_default_mapping(climb: float,
                                                          expected: float) -> None:
    """ArduCopter GUIDED without GUID_OPTIONS bit 3: 0.5 holds, 1 climbs at WPNAV_SPEED_UP
    (2.5 m/s), 0 descends at WPNAV_SPEED_DN (1.5 m/s)."""
    s = AttitudeTargetSettings(thrust=ThrustMeaning.CLIMB_RATE)
    assert thrust_field(_command(climb_rate_m_s=climb), s) == pytest.approx(expected)


def test_bad_attitude_settings_are_settings_errors() -> None:
    with pytest.raises(ControlSettingsError, match="speed_up_m_s"):
        AttitudeTargetSettings(speed_up_m_s=0.0)
