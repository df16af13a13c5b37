"""SIM_MASS_SCALE and SIM_AERO_SCALE: the simulated plant differs from the one the onboard
controller was built for, measurably and as physics predicts (plane trims, copter hover thrust
and drag tilt, rover tyre slip), at boot (`--param`) and at once on a PARAM_SET in flight;
1.0 is the nominal plant, the very same parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from test_autopilot_offboard import actuators
from test_autopilot_support import (
    Message,
    arm,
    command,
    latlon,
    make,
    mission,
    of_type,
    run,
    send,
    set_mode,
    texts,
    upload,
)

from mission_io.mission import MissionItem
from mission_io.rover4ws import Rover4wsCommand
from sitl.autopilot import Autopilot, Flavour, VehicleKind
from sitl.cli import main
from sitl.errors import SettingsError
from sitl.onboard.plane import PlaneController
from sitl.plants.fixed_wing import FixedWing, FixedWingParams
from sitl.plants.quadrotor import QuadrotorParams
from sitl.plants.rigid_body import STANDARD_GRAVITY_M_S2, quaternion_to_euler
from sitl.plants.rover4ws import Rover4wsParams
from sitl.plants.variation import PlantScales, scaled_params

REL = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
Params = tuple[tuple[str, float], ...]


def set_param(ap: Autopilot, name: str, value: float) -> list[Message]:
    return send(ap, mavlink.MAVLink_param_set_message(1, 1, name.encode(), value,
                                                      mavlink.MAV_PARAM_TYPE_REAL32))


def f32(value: float) -> float:
    return float(np.float32(value))  # a REAL32 parameter holds this


def straight_and_level(ap: Autopilot, seconds: float) -> tuple[float, float, float]:
    """Mean throttle, pitch (rad) and airspeed while the plane flies `seconds` more of its
    long straight leg."""
    throttle, pitch, airspeed = [], [], []
    for _ in range(round(seconds / ap.clock.dt_s)):
        ap.step()
        s = ap.state()
        throttle.append(s.throttle)
        pitch.append(s.euler_rad[1])
        airspeed.append(s.airspeed_m_s)
    assert abs(ap.state().velocity_ned_m_s[2]) < 0.1  # level
    return float(np.mean(throttle)), float(np.mean(pitch)), float(np.mean(airspeed))


def plane_on_a_long_leg(params: Params = ()) -> Autopilot:
    ap = make(VehicleKind.PLANE, Flavour.ARDUPILOT, params=params)
    lat, lon = latlon(ap, 5000.0, 0.0)
    upload(ap, mission(ap, [MissionItem(0, REL, 22, z=30.0),
                            MissionItem(0, REL, 16, x=lat, y=lon, z=40.0)]))
    arm(ap)
    set_mode(ap, "AUTO")
    command(ap, mavlink.MAV_CMD_MISSION_START)
    run(ap, 60.0)
    return ap


def trim_of(scales: PlantScales, airspeed_m_s: float) -> tuple[float, float]:
    """(throttle, pitch rad) of the varied plant's own level trim: the physics' prediction."""
    x, u = FixedWing(scaled_params(FixedWingParams(), scales)).trim(airspeed_m_s)
    return float(u[2]), quaternion_to_euler(*(float(v) for v in x[6:10]))[1]


def test_the_plane_trims_as_its_varied_plant_does_and_a_change_applies_at_once() -> None:
    ap = plane_on_a_long_leg()
    throttle, pitch, airspeed = straight_and_level(ap, 10.0)
    nominal = trim_of(PlantScales(), airspeed)
    assert throttle == pytest.approx(nominal[0], abs=2e-3)
    assert pitch == pytest.approx(nominal[1], abs=math.radians(0.05))
    # 20 % heavier in flight: more lift needed, so more angle of attack (level: pitch = alpha)
    # and more induced drag, so more throttle; the TECS integrators find the new trim
    replies = set_param(ap, "SIM_MASS_SCALE", 1.2)
    assert [m.param_value for m in of_type(replies, "PARAM_VALUE")] == [f32(1.2)]
    assert ap.vehicle.scales == PlantScales(f32(1.2), 1.0)
    run(ap, 60.0)
    throttle, pitch, airspeed = straight_and_level(ap, 10.0)
    heavy = trim_of(PlantScales(f32(1.2), 1.0), airspeed)
    assert throttle == pytest.approx(heavy[0], abs=2e-3)
    assert pitch == pytest.approx(heavy[1], abs=math.radians(0.1))
    assert heavy[0] - nominal[0] > 0.03 and heavy[1] - nominal[1] > math.radians(1.5)


def test_weaker_aerodynamics_from_boot_fly_at_more_angle_of_attack() -> None:
    ap = plane_on_a_long_leg((("SIM_AERO_SCALE", 0.8),))
    throttle, pitch, airspeed = straight_and_level(ap, 10.0)
    weak = trim_of(PlantScales(1.0, f32(0.8)), airspeed)
    nominal = trim_of(PlantScales(), airspeed)
    assert throttle == pytest.approx(weak[0], abs=2e-3)
    assert pitch == pytest.approx(weak[1], abs=math.radians(0.05))
    assert weak[1] - nominal[1] > math.radians(2.0)  # C_L(alpha) / 0.8


def copter_hover_and_cruise(params: Params) -> tuple[float, float, float]:
    """(mean motor command hovering at 10 m, mean pitch rad and ground speed cruising north)."""
    ap = make(VehicleKind.COPTER, Flavour.ARDUPILOT, params=params)
    lat, lon = latlon(ap, 1000.0, 0.0)
    upload(ap, mission(ap, [MissionItem(0, REL, 22, z=10.0),
                            MissionItem(0, REL, 16, x=lat, y=lon, z=10.0)]))
    set_mode(ap, "GUIDED")
    arm(ap)
    command(ap, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0)
    run(ap, 20.0)
    hover = []
    for _ in range(500):
        ap.step()
        hover.append(float(np.mean(ap.vehicle.last_u)))
    set_mode(ap, "AUTO")
    command(ap, mavlink.MAV_CMD_MISSION_START)
    run(ap, 60.0)
    pitch, speed = [], []
    for _ in range(500):
        ap.step()
        s = ap.state()
        pitch.append(s.euler_rad[1])
        speed.append(s.groundspeed_m_s)
    return float(np.mean(hover)), float(np.mean(pitch)), float(np.mean(speed))


def test_the_copter_hovers_on_its_weight_and_tilts_against_its_drag() -> None:
    p = QuadrotorParams()
    hover, pitch, speed = copter_hover_and_cruise(())
    assert hover == pytest.approx(p.hover_command, rel=2e-3)
    drag = p.linear_drag_n_s_m[0] * speed + p.quadratic_drag_n_s2_m2[0] * speed**2
    assert math.tan(-pitch) == pytest.approx(drag / (p.mass_kg * STANDARD_GRAVITY_M_S2),
                                             rel=0.03)
    # 25 % heavier: 25 % more hover thrust, and the same drag tilts it less
    hover, pitch, speed = copter_hover_and_cruise((("SIM_MASS_SCALE", 1.25),))
    assert hover == pytest.approx(1.25 * p.hover_command, rel=2e-3)
    assert math.tan(-pitch) == pytest.approx(
        drag / (1.25 * p.mass_kg * STANDARD_GRAVITY_M_S2), rel=0.03)
    # twice the drag: twice the tilt's tangent at the same cruise speed
    hover, pitch, speed = copter_hover_and_cruise((("SIM_AERO_SCALE", 2.0),))
    assert hover == pytest.approx(p.hover_command, rel=2e-3)
    assert math.tan(-pitch) == pytest.approx(
        2.0 * drag / (p.mass_kg * STANDARD_GRAVITY_M_S2), rel=0.03)


def rover_slip_accelerating(params: Params) -> float:
    """Mean longitudinal slip ratio while the wheels speed up by 1 rad/s per second."""
    ap = make(VehicleKind.ROVER4WS, Flavour.ARDUPILOT, params=params)
    set_mode(ap, "GUIDED")
    arm(ap)
    ratios = []
    for i in range(60):
        w = 0.1 * i
        send(ap, actuators(ap, Rover4wsCommand(0.0, 0.0, w, w, w, w).to_controls()))
        for _ in range(10):
            ap.step()
            if i > 20:
                ratios.append(float(np.mean(ap.vehicle.plant.slip(ap.vehicle.x).ratio)))
    return float(np.mean(ratios))


def test_the_rover_slips_as_its_mass_over_its_tyre_stiffness() -> None:
    # steady acceleration a: m a = 4 C_x s with C_x = k F_z (the tyres' stiffness), so the
    # slip s = a / (k g) nominally, and goes with mass / stiffness
    p = Rover4wsParams()
    accel = 1.0 * p.wheel_radius_m
    nominal = rover_slip_accelerating(())
    assert nominal == pytest.approx(accel / (p.long_stiffness_per_load * p.gravity_m_s2),
                                    rel=0.02)
    assert rover_slip_accelerating((("SIM_MASS_SCALE", 2.0),)) == pytest.approx(
        2.0 * nominal, rel=0.01)
    assert rover_slip_accelerating((("SIM_AERO_SCALE", 0.5),)) == pytest.approx(
        2.0 * nominal, rel=0.01)


def test_one_is_the_nominal_plant_itself() -> None:
    plane, copter, rover = FixedWingParams(), QuadrotorParams(), Rover4wsParams()
    assert scaled_params(plane, PlantScales()) is plane
    assert scaled_params(copter, PlantScales()) is copter
    assert scaled_params(rover, PlantScales()) is rover
    assert scaled_params(plane, PlantScales(1.1, 0.9)) != plane
    ap = make(VehicleKind.PLANE, Flavour.PX4, params=(("SIM_MASS_SCALE", 1.3),))
    assert ap.vehicle.plant.params.mass_kg == pytest.approx(1.3 * FixedWingParams().mass_kg)
    controller = ap.vehicle.controller
    assert isinstance(controller, PlaneController)
    assert controller.plant_params is ap.vehicle.nominal_params  # it does not know
    set_param(ap, "SIM_MASS_SCALE", 1.0)
    assert ap.vehicle.plant.params is ap.vehicle.nominal_params


def track(params: Params) -> np.ndarray:
    ap = plane_on_a_long_leg(params)
    states = []
    for _ in range(500):
        ap.step()
        states.append(np.array(ap.vehicle.x))
    return np.array(states)


def test_scales_of_one_fly_bit_for_bit_the_same_track() -> None:
    np.testing.assert_array_equal(
        track((("SIM_MASS_SCALE", 1.0), ("SIM_AERO_SCALE", 1.0))), track(()))


def test_a_scale_out_of_range_is_refused() -> None:
    ap = make(VehicleKind.ROVER4WS, Flavour.PX4, null=True)
    replies = set_param(ap, "SIM_AERO_SCALE", 3.0)
    assert [m.param_value for m in of_type(replies, "PARAM_VALUE")] == [1.0]  # unchanged
    assert texts(replies) == ["SIM_AERO_SCALE must be in 0.5..2, not 3"]
    with pytest.raises(ValueError, match=r"SIM_MASS_SCALE must be in 0\.5\.\.2, not 0\.1"):
        make(VehicleKind.COPTER, Flavour.ARDUPILOT, null=True,
             params=(("SIM_MASS_SCALE", 0.1),))
    with pytest.raises(SettingsError):
        PlantScales(math.nan, 1.0)


def test_the_command_line_refuses_a_bad_scale_in_one_line(
        capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["--vehicle", "plane", "--autopilot", "ardupilot", "--connect",
                 "udpin:127.0.0.1:0", "--param", "SIM_MASS_SCALE=2.5"])
    err = capsys.readouterr().err
    assert code == 2
    assert err == "sitl: error: SIM_MASS_SCALE must be in 0.5..2, not 2.5\n"
