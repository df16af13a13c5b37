"""The steering law (Eq. 24-26): signs, the +-23 deg box with the heading first, the rate
limit, and the decoupled error dynamics the gains are chosen from."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.control.errors import ControlSettingsError
from companion.control.rover import RoverController, RoverControllerSettings
from companion.control.rover_closed_loop import Section, drive, reference_from_sections
from companion.control.rover_geometry import RoverGeometry, axle_angles, axle_motion
from companion.control.rover_plant import KinematicRover, KinematicRoverParams, KinematicRoverState
from companion.control.rover_steering import SteeringAllocator, SteeringGains, steering_law

G = RoverGeometry()
GAINS = SteeringGains()
TAN_LIM = math.tan(G.max_steer_rad)


def test_law_signs() -> None:
    """Left of the path: steer the CoG's velocity right (gamma < 0). Heading left of the
    reference: curve right forwards (kappa < 0), and left when reversing (yaw rate =
    kappa x signed speed, so the same correction of the heading)."""
    gamma, kappa = steering_law(0.1, 0.0, 0.0, 0.0, 1, GAINS)
    assert gamma == pytest.approx(-GAINS.lateral_gain_rad_m * 0.1) and kappa == 0.0
    _, kappa = steering_law(0.0, 0.1, 0.0, 0.0, 1, GAINS)
    assert kappa == pytest.approx(-GAINS.heading_gain_1_m * 0.1)
    _, kappa_back = steering_law(0.0, 0.1, 0.0, 0.0, -1, GAINS)
    assert kappa_back == pytest.approx(-kappa)
    gamma, kappa = steering_law(0.0, 0.0, 0.05, 0.4, 1, GAINS)
    assert (gamma, kappa) == (0.05, 0.4)  # the feed-forward alone on the path


@given(st.floats(-0.2, 0.2), st.floats(-0.35, 0.35))
def test_inside_the_box_the_angles_are_eq26(gamma: float, kappa: float) -> None:
    df, dr, saturated = SteeringAllocator(G).allocate(0.0, gamma, kappa)
    ef, er = axle_angles(gamma, kappa, G)
    if abs(math.tan(ef)) <= TAN_LIM and abs(math.tan(er)) <= TAN_LIM:
        assert (df, dr) == pytest.approx((ef, er), abs=1e-12) and not saturated


@given(st.floats(-1.5, 1.5), st.floats(-0.5, 0.5), st.floats(-0.1, 0.1))
def test_the_box_holds_and_the_heading_comes_first(gamma: float, kappa: float,
                                                   base: float) -> None:
    """Whatever is asked, both axles within +-23 deg; when the curvature alone fits, it is
    kept exactly where the lateral correction would not fit (in tan coordinates the result
    lies on the segment from the curvature-only angles towards the full ones)."""
    df, dr, saturated = SteeringAllocator(G).allocate(base, gamma, kappa)
    assert abs(df) <= G.max_steer_rad + 1e-12 and abs(dr) <= G.max_steer_rad + 1e-12
    bf, br = axle_angles(base, kappa, G)
    if abs(math.tan(bf)) <= TAN_LIM and abs(math.tan(br)) <= TAN_LIM:
        ff, fr = axle_angles(gamma, kappa, G)
        sf = (math.tan(df) - math.tan(bf), math.tan(dr) - math.tan(br))
        full = (math.tan(ff) - math.tan(bf), math.tan(fr) - math.tan(br))
        cross = sf[0] * full[1] - sf[1] * full[0]
        assert cross == pytest.approx(0.0, abs=1e-9)
        assert sf[0] * full[0] + sf[1] * full[1] >= -1e-12
        outside = abs(math.tan(ff)) > TAN_LIM or abs(math.tan(fr)) > TAN_LIM
        assert saturated == outside


def test_the_rate_limit() -> None:
    """From straight to full lock: 2 rad/s, then there."""
    alloc = SteeringAllocator(G)
    alloc.reset(0.0, 0.0)
    target = axle_angles(0.0, 0.5, G)
    seen = []
    for _ in range(20):
        cmd = alloc.step(0.0, 0.0, 0.5, 0.02)
        seen.append((cmd.delta_front_rad, cmd.delta_rear_rad))
    steps = [abs(b[0] - a[0]) for a, b in zip([(0.0, 0.0), *seen], seen, strict=False)]
    assert max(steps) <= G.max_steer_rate_rad_s * 0.02 + 1e-12
    assert steps[0] == pytest.approx(G.max_steer_rate_rad_s * 0.02)
    assert seen[-1] == pytest.approx(target)
    assert not alloc.step(0.0, 0.0, 0.5, 0.02).rate_limited


def test_gains_are_checked() -> None:
    with pytest.raises(ControlSettingsError, match="lateral_gain_rad_m"):
        SteeringGains(lateral_gain_rad_m=-1.0)


@pytest.mark.parametrize("direction", [1, -1])
def test_lateral_error_decays_at_k_s_per_metre_without_turning(direction: int) -> None:
    """The decoupling the gains rest on (rover_steering docstring): a lateral offset with the
    heading on the path decays as exp(-K_s s) over the distance s travelled — by crabbing,
    without a heading error — forwards and in reverse. Near-ideal actuators, 0.6 m/s."""
    ref = reference_from_sections([Section(8.0, 0.0, 0.6, direction)], accel_m_s2=5.0)
    # the proportional law alone (the integral off): its first-order lateral mode
    ctl = RoverController(ref, RoverControllerSettings(gains=SteeringGains(
        preview_s=0.0, lateral_integral_1_m2=0.0)))
    plant = KinematicRover(KinematicRoverParams(steering_time_constant_s=1e-3,
                                                motor_time_constant_s=1e-3))
    d0 = 0.05
    track = drive(ctl, plant, KinematicRoverState(y_m=d0), 20.0)
    travelled = direction * track.x_m
    for s_m in (1.0, 2.0, 3.0):
        k = int((travelled >= s_m).argmax())
        offset = abs(track.y_m[k])
        assert offset == pytest.approx(d0 * math.exp(-GAINS.lateral_gain_rad_m * s_m),
                                       rel=0.1, abs=1e-4)
    assert abs(track.theta_rad).max() < 1e-3  # corrected by crabbing, heading kept
    # the crab is towards the path: velocity to the right of the travel direction (y < 0)
    m = axle_motion(track.delta_cmd_rad[5, 0], track.delta_cmd_rad[5, 1], G)
    assert m.sideslip_rad * direction < -0.01
