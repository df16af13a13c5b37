"""The rover controller in closed loop on the companion's kinematic model (lockstep, seeded):
steering lag, wheel-speed noise and 2 % wheel-radius errors. Judged on the plant's recorded
track against the reference's geometry, not on what the controller believes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.control.rover import (
    RoverController,
    RoverControllerSettings,
    RoverState,
    RoverStatus,
)
from companion.control.rover_closed_loop import (
    RoverTrack,
    Section,
    drive,
    headland_u_turn,
    lane,
    reference_from_sections,
)
from companion.control.rover_command import RoverCommand
from companion.control.rover_geometry import RoverGeometry
from companion.control.rover_plant import KinematicRover, KinematicRoverParams, KinematicRoverState
from companion.control.rover_steering import SteeringGains
from companion.control.rover_wheels import WheelQpSettings

G = RoverGeometry()
PERIOD = 0.02
EPS = WheelQpSettings().slip_tolerance
RADIUS_ERRORS = {
    "all +2 %": (1.02, 1.02, 1.02, 1.02),
    "all -2 %": (0.98, 0.98, 0.98, 0.98),
    "left +2 %, right -2 %": (1.02, 0.98, 1.02, 0.98),
}


def _plant(radius_scale: tuple[float, float, float, float], seed: int,
           noise_rad_s: float = 0.1) -> KinematicRover:
    """Steering lag 0.15 s (and 2 rad/s), motor lag 0.1 s, wheel-speed noise 0.1 rad/s
    (2 cm/s at the rim) per 10 ms step."""
    return KinematicRover(KinematicRoverParams(steering_time_constant_s=0.15,
                                               wheel_radius_scale=radius_scale,
                                               wheel_speed_noise_rad_s=noise_rad_s),
                          np.random.default_rng(seed))


def _assert_steering_within_limits(track: RoverTrack) -> None:
    cmd, meas = track.delta_cmd_rad, track.delta_rad
    assert np.abs(cmd).max() <= G.max_steer_rad + 1e-12
    assert np.abs(meas).max() <= G.max_steer_rad + 1e-12
    rate = np.abs(np.diff(cmd, axis=0)).max() / PERIOD
    assert rate <= G.max_steer_rate_rad_s * (1 + 1e-9)
    assert np.abs(track.wheel_cmd_rad_s).max() <= G.max_wheel_speed_rad_s + 1e-9


def _u_turn_error(track: RoverTrack, lane_m: float, radius_m: float) -> np.ndarray:
    """Distance of the CoG from the U-turn's geometry: the lane y = 0, the half circle about
    (lane_m, R), the lane y = 2R."""
    x, y = track.x_m, track.y_m
    arc = np.abs(np.hypot(x - lane_m, y - radius_m) - radius_m)
    lanes = np.where(y < radius_m, np.abs(y), np.abs(y - 2 * radius_m))
    return np.where(x > lane_m, arc, lanes)


@pytest.mark.parametrize("pattern", sorted(RADIUS_ERRORS))
@pytest.mark.parametrize("seed", [1, 2])
def test_lane_following_with_disturbances(pattern: str, seed: int) -> None:
    """A 40 m lane at 1.2 m/s from 0.1 m off and 3 deg askew: cross-track RMS < 0.10 m (it
    is ~0.02), the last 30 m within 3 cm, stopped at the lane's end."""
    ref = reference_from_sections(lane(40.0, 1.2))
    ctl = RoverController(ref)
    start = KinematicRoverState(y_m=0.1, theta_rad=math.radians(3.0))
    track = drive(ctl, _plant(RADIUS_ERRORS[pattern], seed), start, 60.0, PERIOD)
    assert track.done
    cte = np.abs(track.y_m)
    assert math.sqrt(float(np.mean(cte ** 2))) < 0.10
    assert cte[track.x_m > 10.0].max() < 0.03
    assert track.x_m[-1] == pytest.approx(40.0, abs=0.1)
    _assert_steering_within_limits(track)


def test_lane_following_random_radius_errors() -> None:
    rng = np.random.default_rng(7)
    for _ in range(3):
        fl, fr, rl, rr = (float(v) for v in 1.0 + rng.uniform(-0.02, 0.02, 4))
        ref = reference_from_sections(lane(30.0, 1.2))
        track = drive(RoverController(ref), _plant((fl, fr, rl, rr), int(rng.integers(1 << 30))),
                      KinematicRoverState(y_m=-0.05), 50.0, PERIOD)
        assert track.done
        assert math.sqrt(float(np.mean(track.y_m ** 2))) < 0.10
        assert np.abs(track.y_m[track.x_m > 8.0]).max() < 0.03


@pytest.mark.parametrize("radius_m", [1.8, 2.0, 2.5])
def test_headland_u_turn(radius_m: float) -> None:
    """A lane, a half circle of 1.8-2.5 m at 0.8 m/s, the lane back: the steering within
    +-23 deg and 2 rad/s all along; the lanes within 0.10 m RMS; the arc within 0.10 m
    (0.2 m at 1.8 m, where the counter-phase angle, 22.6 deg, leaves the feedback 0.4 deg);
    home heading back along the second lane."""
    lane_m = 10.0
    ref = reference_from_sections(headland_u_turn(radius_m, lane_m))
    track = drive(RoverController(ref), _plant((1.02, 0.98, 1.02, 0.98), 3), KinematicRoverState(),
                  80.0, PERIOD)
    assert track.done
    _assert_steering_within_limits(track)
    err = _u_turn_error(track, lane_m, radius_m)
    on_arc = track.x_m > lane_m
    assert on_arc.sum() > 100
    assert float(np.sqrt(np.mean(err[~on_arc] ** 2))) < 0.10
    assert err[on_arc].max() < (0.2 if radius_m < 2.0 else 0.1)
    assert track.x_m[-1] == pytest.approx(0.0, abs=0.1)
    assert track.y_m[-1] == pytest.approx(2 * radius_m, abs=0.05)
    assert math.cos(track.theta_rad[-1]) == pytest.approx(-1.0, abs=1e-3)


def test_multi_point_turn_with_reverse_and_crab() -> None:
    """Forward, reverse on a curve, forward, a crab: the controller stops at each cusp, waits
    there until the steering has swung, drives every piece in its direction and ends on the
    reference's end pose."""
    ref = reference_from_sections([Section(4.0, 0.0, 0.8), Section(3.0, 0.4, 0.5, -1),
                                   Section(3.0, -0.3, 0.8), Section(2.0, 0.0, 0.6, 1,
                                                                    math.radians(15.0))])
    track = drive(RoverController(ref), _plant((1.0, 1.0, 1.0, 1.0), 4, 0.05),
                  KinematicRoverState(), 80.0, PERIOD)
    assert track.done
    _assert_steering_within_limits(track)
    pieces = np.array([s.projection.piece for s in track.statuses])
    switches = np.flatnonzero(np.diff(pieces)) + 1
    assert pieces[0] == 0 and pieces[-1] == 2 and len(switches) == 2
    for k in switches:
        # arrived (past the cusp by less than 5 cm), waits at rest for the steering to swing
        assert track.statuses[k - 1].projection.remaining_m < 0.05
        assert track.statuses[k].waiting_for_steering
        waiting = k + int(np.argmin([s.waiting_for_steering for s in track.statuses[k:]]))
        assert waiting - k > 5
        assert abs(track.speed_m_s[waiting]) <= 0.02  # at rest before it reverses
        assert abs(track.statuses[k].projection.lateral_error_m) < 0.05
    waits = np.array([s.waiting_for_steering for s in track.statuses])
    reversing = (pieces == 1) & ~waits
    assert reversing.sum() > 100 and (track.speed_m_s[reversing] < 0.021).all()
    assert (np.array([s.speed_cmd_m_s for s in track.statuses])[reversing] < 0.0).all()
    assert np.abs(track.lateral_error_m).max() < 0.05
    assert (track.x_m[-1], track.y_m[-1]) == pytest.approx((ref.x_m[-1], ref.y_m[-1]), abs=0.03)


class _EqualWheelSpeeds:
    """The baseline of the issue's comparison: the same controller, every wheel at the CoG's
    speed (no ICR geometry)."""

    def __init__(self, controller: RoverController) -> None:
        self.controller = controller

    def step(self, state: RoverState) -> tuple[RoverCommand, RoverStatus]:
        command, status = self.controller.step(state)
        w = status.speed_cmd_m_s / G.wheel_radius_m
        return RoverCommand(command.delta_front_rad, command.delta_rear_rad, (w, w, w, w)), status


def test_slip_within_eps_except_while_steering_and_far_below_equal_speeds() -> None:
    """On the 2 m U-turn (nominal plant, no noise): wherever the steering stood still over
    the control period, every wheel's slip (the plant's: its rigid-body motion against the
    wheel's speed) is within eps; the equal-speed baseline slips > 10x more in the turn."""
    ref = reference_from_sections(headland_u_turn(2.0, 6.0))
    nominal = KinematicRoverParams()
    ours = drive(RoverController(ref), KinematicRover(nominal), KinematicRoverState(), 60.0)
    base = drive(_EqualWheelSpeeds(RoverController(ref)), KinematicRover(nominal),
                 KinematicRoverState(), 60.0)

    def still_and_moving(track: RoverTrack) -> np.ndarray:
        moved = np.abs(np.diff(track.delta_rad, axis=0)).max(axis=1) / PERIOD
        return np.concatenate([moved < 1e-3, [False]]) & (np.abs(track.speed_m_s) > 0.1)

    steady = still_and_moving(ours)
    assert steady.sum() > 500
    assert ours.max_slip_ratio[steady].max() <= EPS
    turning = (ours.x_m > 6.5) & steady
    base_turning = (base.x_m > 6.5) & still_and_moving(base)
    assert turning.sum() > 50 and base_turning.sum() > 50
    assert np.median(base.max_slip_ratio[base_turning]) > 10 * ours.max_slip_ratio[turning].max()
    assert np.median(base.max_slip_ratio[base_turning]) > 0.05


def test_the_settings_reach_the_controller() -> None:
    """A gentler lateral gain converges more slowly: the settings are the ones used (the
    proportional law alone, the lateral integral off)."""
    ref = reference_from_sections(lane(12.0, 1.0))
    errors = []
    for k_s in (1.0, 0.3):
        from companion.control.rover_steering import SteeringGains

        ctl = RoverController(ref, RoverControllerSettings(gains=SteeringGains(
            lateral_gain_rad_m=k_s, lateral_integral_1_m2=0.0)))
        track = drive(ctl, KinematicRover(), KinematicRoverState(y_m=0.2), 20.0)
        errors.append(abs(track.y_m[(track.x_m >= 3.0).argmax()]))
    assert errors[0] < 0.5 * errors[1]


def _cross_slope_u_turn(integral_1_m2: float) -> tuple[RoverTrack, float]:
    """Two 15 m lanes and a 2.5 m U-turn on a cross-slope that leaves the tyres a 0.04 rad
    crab (the simulator's Parcel F: its rows along a 24 % slope): the body slides towards -y
    in the world whichever way it heads."""
    lane_m, radius_m = 15.0, 2.5
    ref = reference_from_sections(headland_u_turn(radius_m, lane_m))
    gains = SteeringGains(lateral_integral_1_m2=integral_1_m2)
    plant = KinematicRover(KinematicRoverParams(crab_per_gradient=(0.0, -0.04)))
    ctl = RoverController(ref, RoverControllerSettings(gains=gains))
    return drive(ctl, plant, KinematicRoverState(), 90.0, PERIOD), lane_m


def test_a_cross_slope_is_held_by_the_world_frame_integral() -> None:
    """Proportional only, the crab leaves the lanes ~alpha / K_s = 4 cm off (the side the slope
    pushes, on both lanes) and the turn 5 cm; with the lateral integral the first lane is within
    6 mm once 8 m are driven, the turn within 1.5 cm, and the second lane — heading the other
    way, where the crab flips sign in the body — within 1.5 cm from its start and 5 mm over its
    last 7 m (a scalar integral would start it off by twice the offset)."""
    prop, lane_m = _cross_slope_u_turn(0.0)
    assert prop.done
    first = (prop.x_m > 6.0) & (prop.x_m < lane_m) & (prop.y_m < 2.5)
    second = (prop.x_m < lane_m - 6.0) & (prop.y_m > 2.5)
    assert np.median(prop.y_m[first]) == pytest.approx(-0.04, abs=0.01)
    assert np.median(prop.y_m[second] - 5.0) == pytest.approx(-0.04, abs=0.01)
    track, _ = _cross_slope_u_turn(0.25)
    assert track.done
    _assert_steering_within_limits(track)
    on_first = (track.x_m > 8.0) & (track.x_m < lane_m) & (track.y_m < 2.5)
    on_second = (track.x_m < lane_m) & (track.y_m > 2.5)
    late_second = on_second & (track.x_m < lane_m - 8.0)
    assert np.abs(track.y_m[on_first]).max() < 0.006
    assert _u_turn_error(track, lane_m, 2.5)[track.x_m > lane_m].max() < 0.015
    assert np.abs(track.y_m[on_second] - 5.0).max() < 0.015
    assert np.abs(track.y_m[late_second] - 5.0).max() < 0.005
