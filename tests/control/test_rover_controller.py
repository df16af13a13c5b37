"""The rover controller's API for the loop runner: the NED/FRD state conversion, time steps
(first, repeated, gaps), missing steering feedback, the end of the route, reset/follow."""

from __future__ import annotations

import math

import pytest

from companion.control.errors import ControlSettingsError
from companion.control.rover import RoverController, RoverControllerSettings, RoverState
from companion.control.rover_closed_loop import Section, lane, reference_from_sections
from companion.control.rover_geometry import RoverGeometry, axle_angles
from companion.control.rover_wheels import WheelMode

G = RoverGeometry()


def test_from_ned() -> None:
    """North-east-down, yaw clockwise from north, FRD body axes, steering + right
    (`mission_io.rover4ws`) -> x east, y north, theta counter-clockwise from east, + left."""
    s = RoverState.from_ned(1.5, north_m=10.0, east_m=3.0, yaw_rad=0.0, vx_body_m_s=1.0,
                            vy_body_m_s=0.0, yaw_rate_frd_rad_s=0.1,
                            delta_front_right_rad=0.2, delta_rear_right_rad=-0.2)
    assert (s.time_s, s.x_m, s.y_m) == (1.5, 3.0, 10.0)
    assert s.theta_rad == pytest.approx(math.pi / 2)  # facing north
    assert s.yaw_rate_rad_s == -0.1  # a right turn is clockwise
    assert (s.delta_front_rad, s.delta_rear_rad) == (-0.2, 0.2)
    back = RoverState.from_ned(0.0, 0.0, 0.0, math.pi / 2, -0.6, 0.8, 0.0)
    assert back.theta_rad == pytest.approx(0.0) and back.speed_m_s == pytest.approx(-1.0)
    assert back.delta_front_rad is None


def _state(t: float, x: float = 0.0, y: float = 0.0, df: float | None = 0.0,
           dr: float | None = 0.0, v: float = 0.0) -> RoverState:
    return RoverState(t, x, y, 0.0, v, 0.0, df, dr)


def test_repeated_stamps_do_not_move_the_steering_and_gaps_are_capped() -> None:
    ctl = RoverController(reference_from_sections(lane(10.0)))
    first, _ = ctl.step(_state(0.0, y=0.5))
    assert abs(first.delta_front_rad) == pytest.approx(G.max_steer_rate_rad_s * 0.02)
    again, _ = ctl.step(_state(0.0, y=0.5))
    assert again.delta_front_rad == first.delta_front_rad
    later, _ = ctl.step(_state(10.0, y=0.5))  # a 10 s gap counts as max_gap_s
    assert abs(later.delta_front_rad - first.delta_front_rad) == pytest.approx(
        G.max_steer_rate_rad_s * RoverControllerSettings().max_gap_s)


def test_without_steering_feedback_the_command_stands_for_it() -> None:
    df, dr = axle_angles(0.0, 0.4, G)
    ref = reference_from_sections([Section(5.0, 0.4, 0.8)])
    ctl = RoverController(ref)
    for k in range(30):  # let the steering command reach the turn
        command, status = ctl.step(RoverState(0.02 * k, 0.0, 0.0, 0.0, 0.0, 0.0))
    assert (command.delta_front_rad, command.delta_rear_rad) == pytest.approx((df, dr),
                                                                              abs=0.02)
    assert status.wheels.mode is WheelMode.ICR
    fl, fr = command.wheel_speeds_rad_s[:2]
    assert fr > fl > 0.0  # the right wheels are outside a left turn


def test_waits_for_the_steering_before_it_drives() -> None:
    ref = reference_from_sections([Section(5.0, 0.4, 0.8)])
    ctl = RoverController(ref)
    command, status = ctl.step(_state(0.0, df=0.0, dr=0.0))  # wheels straight, a turn asked
    assert status.waiting_for_steering and command.wheel_speeds_rad_s == (0.0,) * 4
    df, dr = axle_angles(0.0, 0.4, G)
    _, status = ctl.step(_state(0.02, df=df, dr=dr))
    assert not status.waiting_for_steering and status.speed_cmd_m_s > 0.0


def test_at_the_end_it_stops_and_says_done() -> None:
    ref = reference_from_sections(lane(3.0))
    ctl = RoverController(ref)
    _, status = ctl.step(_state(0.0))
    assert not status.done and not ctl.done
    for k in range(1, 3):  # the search catches up 2 m a step (its window)
        command, status = ctl.step(_state(0.02 * k, x=3.0))
        assert status.done is (k == 2)
    assert ctl.done
    assert command.wheel_speeds_rad_s == (0.0,) * 4
    assert status.wheels.mode is WheelMode.STANDSTILL
    ctl.reset()
    assert not ctl.done
    ctl.follow(reference_from_sections(lane(5.0)))
    _, status = ctl.step(_state(0.0, x=3.0))
    assert not status.done and status.projection.s_m == pytest.approx(2.0)  # 2 m per step


def test_settings_are_checked() -> None:
    with pytest.raises(ControlSettingsError, match="period_s"):
        RoverControllerSettings(period_s=0.0)
    with pytest.raises(ControlSettingsError, match="creep_speed_m_s"):
        RoverControllerSettings(creep_speed_m_s=5.0)
    with pytest.raises(ControlSettingsError, match="speed_preview_s"):
        RoverControllerSettings(speed_preview_s=-1.0)


def test_a_non_finite_state_is_an_error_naming_the_field() -> None:
    ctl = RoverController(reference_from_sections(lane(5.0)))
    with pytest.raises(ControlSettingsError, match=r"state\.y_m is not finite \(nan\)"):
        ctl.step(RoverState(0.0, 0.0, math.nan, 0.0, 0.0, 0.0))
    # an unknown steering angle is not an error: the command stands for it
    command, status = ctl.step(RoverState(0.0, 0.0, 0.1, 0.0, 0.0, 0.0, math.nan, 0.0))
    assert math.isfinite(command.delta_front_rad) and math.isfinite(status.speed_cmd_m_s)
