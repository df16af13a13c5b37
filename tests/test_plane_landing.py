"""The plane's landing, planned: from the final approach fix a glide slope aimed so that the
flare ends at the NAV_LAND point, touchdown within 30 m of it on several headings, in calm air
and in 3 m/s of head- and crosswind, the motor off for the ground roll and disarmed once
stopped; an approach too steep loiters down first; LAND mode lands ahead on the course. On the
recorded track (in-process, deterministic)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from flight_support import Flight, fly
from test_autopilot_support import arm, make, run, set_mode, texts

from mission_io.geo import LocalFrame
from mission_io.mission import Mission, MissionItem, MissionType
from sitl.autopilot import Flavour, VehicleKind
from sitl.autopilot.navigation import PlaneLanding
from sitl.environment import WindParams
from sitl.onboard.plane import flare_shape

HOME = (44.61535, 7.9253, 270.0)
REL = 3


def landing_mission(heading_deg: float, fix_alt_m: float = 25.0) -> Mission:
    """Take off away from the runway, come round over a waypoint 450 m out, then the final
    approach fix 200 m before the NAV_LAND point (home) at `fix_alt_m`: a 7 deg glide."""
    frame = LocalFrame(*HOME)
    u = np.array([math.cos(math.radians(heading_deg)), math.sin(math.radians(heading_deg))])

    def at(command: int, distance_m: float, alt_m: float) -> MissionItem:
        lat, lon = frame.to_geodetic(*(float(v) for v in -distance_m * u))
        return MissionItem(0, REL, command, x=lat, y=lon, z=alt_m)

    items = [MissionItem(0, 0, 16, x=HOME[0], y=HOME[1], z=HOME[2]), at(22, 150.0, 30.0),
             at(16, 450.0, 40.0), at(16, 200.0, fix_alt_m), at(21, 0.0, 0.0)]
    items = [MissionItem(i, it.frame, it.command, x=it.x, y=it.y, z=it.z)
             for i, it in enumerate(items)]
    return Mission.from_items(items, mission_type=MissionType.MISSION, home_at_seq0=True)


def touchdown(flight: Flight, heading_deg: float) -> tuple[float, float, int]:
    """(along, across) of the touchdown from the NAV_LAND point (at the frame's origin), and
    its row."""
    airborne = np.flatnonzero(flight.track[:, 6] < 0.5)
    row = int(airborne[-1] + 1)
    u = np.array([math.cos(math.radians(heading_deg)), math.sin(math.radians(heading_deg))])
    p = flight.track[row, 1:3]
    return float(p @ u), float(p @ np.array([-u[1], u[0]])), row


@pytest.mark.parametrize(("heading_deg", "wind"), [
    (0.0, "calm"), (90.0, "calm"), (225.0, "calm"), (225.0, "head"), (225.0, "cross")])
def test_touches_down_at_the_land_point(heading_deg: float, wind: str) -> None:
    winds = {"calm": None,
             # blowing from ahead of the landing direction, and from its left
             "head": WindParams(speed_m_s=3.0, from_deg=heading_deg, sigma_m_s=(0, 0, 0)),
             "cross": WindParams(speed_m_s=3.0, from_deg=heading_deg - 90.0,
                                 sigma_m_s=(0, 0, 0))}
    flight = fly(landing_mission(heading_deg), wind=winds[wind], limit_s=300.0)
    assert not flight.ap.crashed, flight.texts()
    along, across, row = touchdown(flight, heading_deg)
    print(f"heading {heading_deg:g}, {wind}: touchdown {along:.1f} m along, {across:.1f} m "
          f"across the NAV_LAND point")
    assert math.hypot(along, across) < 30.0
    # landed and disarmed, stopped near the point, MISSION_ITEM_REACHED for NAV_LAND too
    assert not flight.ap.armed and flight.ap.vehicle.on_ground
    assert flight.reached() == [1, 2, 3, 4]
    stop = flight.track[-1, 1:3]
    assert np.linalg.norm(stop) < 30.0
    # a flare, not a crash: the sink rate at touchdown is a small fraction of the limit
    sink = (flight.track[row, 3] - flight.track[row - 1, 3]) / flight.ap.clock.dt_s
    assert 0.0 <= sink < 1.0


def test_the_motor_is_off_for_the_ground_roll() -> None:
    flight = fly(landing_mission(0.0), limit_s=300.0)
    _, _, row = touchdown(flight, 0.0)
    assert flight.track[row - 50, 7] > 0.3  # a powered flare (the propeller brakes hard)
    # touched down: the motor off from the next navigation tick (10 Hz) on
    assert np.all(flight.track[row + 10:, 7] == 0.0)
    # from touchdown to standstill: decelerating all the way (no thrust on the roll)
    speeds = np.hypot(*np.diff(flight.track[row:, 1:3], axis=0).T) / flight.ap.clock.dt_s
    moving = speeds > 0.5
    assert np.all(np.diff(speeds[moving]) <= 1e-9)


def test_an_approach_too_steep_loiters_down_first() -> None:
    # the fix at 80 m, 200 m out: 22 deg, more than the plane can glide
    flight = fly(landing_mission(90.0, fix_alt_m=80.0), limit_s=500.0)
    assert not flight.ap.crashed, flight.texts()
    along, across, _ = touchdown(flight, 90.0)
    print(f"after loitering down: touchdown {along:.1f} m along, {across:.1f} m across")
    assert math.hypot(along, across) < 30.0 and not flight.ap.armed
    # it circled near the fix before the final approach: turned through more than a full
    # circle between the fix and the touchdown
    reached_fix = np.flatnonzero(np.linalg.norm(flight.track[:, 1:3] - (0.0, -200.0),
                                                axis=1) < 35.0)[0]
    course = np.unwrap(np.arctan2(*np.diff(flight.track[reached_fix:, 1:3], axis=0).T[::-1]))
    assert np.ptp(course) > 2 * math.pi


def test_land_mode_lands_ahead_on_the_course() -> None:
    ap = make(VehicleKind.PLANE, Flavour.PX4)
    out = arm(ap) + set_mode(ap, "AUTO.TAKEOFF")
    run(ap, 40.0, sink=out)
    out += set_mode(ap, "AUTO.LAND")
    landing = ap._proc
    assert isinstance(landing, PlaneLanding)
    run(ap, 200.0, until=lambda a: not a.armed or a.crashed, sink=out)
    assert not ap.crashed and not ap.armed, texts(out)
    assert "Landed, disarming" in texts(out)
    n, e, _ = ap.state().position_ned_m
    assert math.hypot(n - landing.position_ned_m[0], e - landing.position_ned_m[1]) < 30.0


def test_the_exponential_flare() -> None:
    # from 3 m at the 7 deg glide's 1.4 m/s to a 0.4 m/s touchdown: tau = 3 / (1.4 - 0.4)
    tau, time_s = flare_shape(3.0, 1.4, 0.4)
    assert tau == pytest.approx(3.0)
    h0 = tau * 0.4
    assert (3.0 + h0) * math.exp(-time_s / tau) - h0 == pytest.approx(0.0, abs=1e-12)
    # a glide hardly steeper than the touchdown sink does not flare for ever
    assert flare_shape(3.0, 0.41, 0.4)[0] == 6.0
