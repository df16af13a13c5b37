"""The rover's no-slip kinematics: Eq. 26 and its inverse, every wheel axis through one ICR,
the degenerate configurations, and agreement with the simulator's plant (mirrored signs)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.control.rover_geometry import (
    RoverGeometry,
    axle_angles,
    axle_motion,
    fitted_twist,
    icr_m,
    icr_rim_speeds_m_s,
    wheel_slip,
)
from companion.planning.vehicle import RoverGeometry as PlanningGeometry
from companion.rover4ws import RoverGeometryError
from sitl.plants.rover4ws import Rover4wsParams, ackermann_wheel_angles, icr_wheel_speeds

G = RoverGeometry()
LIM = G.max_steer_rad
angle = st.floats(-LIM, LIM)


@given(st.floats(-0.3, 0.3), st.floats(-0.5, 0.5))
def test_eq26_is_the_inverse_of_the_axle_motion(gamma: float, kappa: float) -> None:
    df, dr = axle_angles(gamma, kappa, G)
    m = axle_motion(df, dr, G)
    assert m.sideslip_rad == pytest.approx(gamma, abs=1e-12)
    assert m.curvature_1_m == pytest.approx(kappa, abs=1e-12)


def test_eq26_signs_crab_and_counter_phase() -> None:
    """kappa = 0: both axles at gamma (a crab; the paper's rear row would give -gamma, it
    counts the rear the other way); gamma = 0 with a = b: counter-phase, front left for a
    left turn, ICR abeam the CoG on the left at 1 / kappa."""
    df, dr = axle_angles(0.2, 0.0, G)
    assert df == pytest.approx(0.2) and dr == pytest.approx(0.2)
    df, dr = axle_angles(0.0, 0.4, G)
    assert df == pytest.approx(math.atan(0.75 * 0.4)) and dr == pytest.approx(-df)
    icr = icr_m(df, dr, G)
    assert icr is not None
    assert icr[0] == pytest.approx(0.0, abs=1e-12) and icr[1] == pytest.approx(1 / 0.4)


@settings(max_examples=200)
@given(angle, angle)
def test_every_wheel_axis_passes_through_the_icr(df: float, dr: float) -> None:
    m = axle_motion(df, dr, G)
    icr = icr_m(df, dr, G)
    for (px, py), heading in zip(G.wheel_positions_m(), m.wheel_angles_rad, strict=True):
        if icr is None:
            # parallel (or the ICR past 1e9 m): all wheels alike
            assert heading == pytest.approx(df, abs=1e-8)
            continue
        # the ICR lies on the wheel's axis: perpendicular to its heading through its centre
        along = (icr[0] - px) * math.cos(heading) + (icr[1] - py) * math.sin(heading)
        assert along == pytest.approx(0.0, abs=1e-9 * max(1.0, abs(icr[1])))


@settings(max_examples=200)
@given(angle, angle, st.floats(-1.6, 1.6))
def test_icr_speeds_roll_every_wheel_without_slip(df: float, dr: float, v: float) -> None:
    """The rigid-body motion of the twist moves every wheel along its heading at its ICR
    rim speed: Omega_ij r_ij equal for all wheels (paper Eq. 28-29)."""
    m = axle_motion(df, dr, G)
    rims = icr_rim_speeds_m_s(v, df, dr, G)
    slip = wheel_slip(v * m.vx, v * m.vy, v * m.curvature_1_m, df, dr, rims, G)
    assert max(abs(s) for s in slip.ratio) < 1e-9
    assert max(abs(s) for s in slip.lateral_m_s) < 1e-12
    icr = icr_m(df, dr, G)
    if icr is not None and abs(v) > 1e-3:
        r_cog = math.hypot(*icr)
        for (px, py), rim in zip(G.wheel_positions_m(), rims, strict=True):
            omega = rim / math.hypot(icr[0] - px, icr[1] - py)
            assert omega == pytest.approx(abs(v) / r_cog * math.copysign(1.0, v), rel=1e-9)


@settings(max_examples=100)
@given(angle, angle, st.floats(-1.6, 1.6))
def test_agrees_with_the_simulators_plant_mirrored(df: float, dr: float, v: float) -> None:
    """The simulator counts steering + right (y right): mirrored, the wheel headings and the
    slip-free wheel speeds are the same numbers."""
    p = Rover4wsParams()
    m = axle_motion(df, dr, G)
    assert [-a for a in m.wheel_angles_rad] == pytest.approx(
        list(ackermann_wheel_angles(-df, -dr, p)), abs=1e-12)
    assert [r / G.wheel_radius_m for r in icr_rim_speeds_m_s(v, df, dr, G)] == pytest.approx(
        list(icr_wheel_speeds(v, -df, -dr, p)), abs=1e-9)


def test_parallel_axles_put_the_icr_at_infinity() -> None:
    for d in (0.0, 0.3, -0.4):
        m = axle_motion(d, d, G)
        assert icr_m(d, d, G) is None
        assert m.parallel and m.curvature_1_m == 0.0
        assert m.sideslip_rad == pytest.approx(d)
        assert m.rim_factors == pytest.approx((1.0, 1.0, 1.0, 1.0))


def test_icr_between_the_wheels_rolls_the_inner_wheels_backwards() -> None:
    """Far beyond the 23 deg range the ICR falls between the left and right wheels: the inner
    (left) wheels roll backwards, still without slip."""
    df, dr = 1.2, -1.2
    icr = icr_m(df, dr, G)
    assert icr is not None and 0.0 < icr[1] < 0.5 * G.track_m
    m = axle_motion(df, dr, G)
    fl, fr, rl, rr = m.rim_factors
    assert fl < 0.0 and rl < 0.0 and fr > 0.0 and rr > 0.0
    rims = icr_rim_speeds_m_s(0.3, df, dr, G)
    slip = wheel_slip(0.3 * m.vx, 0.3 * m.vy, 0.3 * m.curvature_1_m, df, dr, rims, G)
    assert max(abs(s) for s in slip.ratio) < 1e-9


def test_a_wheel_at_the_icr_turns_on_the_spot() -> None:
    """ICR at the front-left wheel (a, w/2): front straight, rear at atan(-L / (w/2)). The
    front-left wheel stands still, the rear-left one (abeam the ICR) rolls sideways, and the
    ICR speeds still slip nowhere."""
    dr = math.atan(-G.wheelbase_m / (0.5 * G.track_m))
    m = axle_motion(0.0, dr, G)
    assert m.rim_factors[0] == 0.0
    assert m.wheel_angles_rad[2] == pytest.approx(math.pi / 2)
    assert min(abs(r) for r in m.rim_factors[1:]) > 1.0
    rims = icr_rim_speeds_m_s(0.2, 0.0, dr, G)
    slip = wheel_slip(0.2 * m.vx, 0.2 * m.vy, 0.2 * m.curvature_1_m, 0.0, dr, rims, G)
    assert max(abs(s) for s in slip.lateral_m_s) < 1e-12


@given(angle, angle, st.floats(0.1, 1.6))
def test_fitted_twist_is_exact_for_wheels_that_agree(df: float, dr: float, v: float) -> None:
    m = axle_motion(df, dr, G)
    vx, vy, r = fitted_twist(df, dr, icr_rim_speeds_m_s(v, df, dr, G), G)
    assert (vx, vy, r) == pytest.approx((v * m.vx, v * m.vy, v * m.curvature_1_m), abs=1e-9)


def test_bad_geometry_is_refused() -> None:
    with pytest.raises(RoverGeometryError, match="track_m"):
        RoverGeometry(track_m=0.0)
    with pytest.raises(RoverGeometryError, match="max_steer_rad"):
        RoverGeometry(max_steer_rad=math.pi / 2)
    with pytest.raises(RoverGeometryError, match="front_axle_m"):
        RoverGeometry(front_axle_m=math.nan)
    with pytest.raises(ValueError, match="footprint_discs"):  # the family subclasses it
        RoverGeometry(footprint_discs=0)


def test_the_planner_and_the_controller_share_one_geometry() -> None:
    assert PlanningGeometry is RoverGeometry
    # both axles at full lock, counter-phase: L / (2 tan 23 deg) = 1.77 m (a = b)
    assert G.min_turn_radius_m == pytest.approx(1.5 / (2.0 * math.tan(LIM)))
