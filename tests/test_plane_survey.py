"""The SITL plane's own AUTO flies a survey from `mission-io survey` as ArduPlane and PX4 do:
lane by lane (every lane's camera stretch covered, items reached in order), a photo every
trigger distance along each lane and none between them (CAMERA_TRIGGER, CAMERA_FEEDBACK), and
a landing back at home that touches down at the NAV_LAND point and disarms. On the recorded
track of the Parcel F survey over the parcel-f hillside (the paper's case, 150 m), and of a
6-lane survey on flat ground."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from flight_support import Flight, fly, lanes_flown, photo_positions
from survey_support import PARCEL_F, camera_segments
from test_autopilot_support import command, make, of_type

from mission_io.cli import main as mission_io_main
from mission_io.waypoints import read_waypoints
from sitl.autopilot import Flavour, VehicleKind
from sitl.environment import parcel_f_hillside

CMD_LAND = 21


def survey(tmp: Path, *args: str) -> Path:
    out = tmp / "survey.waypoints"
    assert mission_io_main(["survey", str(PARCEL_F), "--camera", "rededge", *args,
                            "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module", params=list(Flavour))
def parcel_f(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
             ) -> Flight:
    path = survey(tmp_path_factory.mktemp("parcel_f"), "--height-m", "150", "--terrain",
                  "parcel-f")
    return fly(path, terrain=parcel_f_hillside(), flavour=request.param)


@pytest.fixture(scope="module")
def six_lanes(tmp_path_factory: pytest.TempPathFactory) -> Flight:
    # 50 m over flat ground: 13.3 m between lanes, a photo every 5 m (3 Hz at 12 m/s)
    path = survey(tmp_path_factory.mktemp("six"), "--height-m", "50", "--trigger-hz", "3")
    return fly(path)


def trigger_distance(flight: Flight) -> float:
    (distance,) = {it.param1 for it in flight.mission.items if it.command == 206
                   and it.param1 > 0}
    return distance


def check_lanes(flight: Flight, lanes: int) -> None:
    assert not flight.ap.crashed, flight.texts()
    first = 1 if flight.ap.flavour is Flavour.ARDUPILOT else 0
    runner = flight.ap.runner
    assert runner is not None
    assert flight.reached() == list(range(first, len(runner.items)))  # every item, in order
    flown = lanes_flown(flight, corridor_m=5.0)
    assert len(flown) == lanes
    for k, lane in enumerate(flown):
        print(f"lane {k}: {lane.covered_m:.0f} of {lane.length_m:.0f} m within 5 m, "
              f"cross-track max {lane.max_cross_track_m:.2f} m, "
              f"RMS {lane.rms_cross_track_m:.2f} m, past 40 m "
              f"{lane.settled_max_cross_track_m:.2f} m")
        assert lane.covered_m >= lane.length_m - 1.0  # the whole lane, to the metre
        assert lane.rms_cross_track_m < 2.0
        assert lane.settled_max_cross_track_m < 2.0  # on the line once out of the turn


def check_photos(flight: Flight) -> None:
    """Every photo on a lane, spaced by the trigger distance (+-1 m), from the lane start."""
    distance = trigger_distance(flight)
    photos = photo_positions(flight)
    on_a_lane = np.zeros(len(photos), dtype=bool)
    for segment in camera_segments(flight.mission):
        a = np.array(flight.ned(segment.start))
        b = np.array(flight.ned(segment.end))
        length = float(np.linalg.norm(b - a))
        u = (b - a) / length
        rel = photos - a
        along = rel @ u
        across = rel @ np.array([-u[1], u[0]])
        mine = (np.abs(across) < 5.0) & (along > -2.0) & (along < length + 2.0)
        on_a_lane |= mine
        lane = np.sort(along[mine])
        spacing = np.diff(lane)
        print(f"{len(lane)} photos from {lane[0]:.2f} m to {lane[-1]:.2f} m of {length:.0f}, "
              f"spacing {spacing.min():.2f}..{spacing.max():.2f} m")
        assert abs(lane[0]) < 2.0  # DO_SET_CAM_TRIGG_DIST param3 1: a photo at the start
        assert np.all(np.abs(spacing - distance) <= 1.0)
        assert length - lane[-1] < distance + 1.0  # to the end of the lane
    assert np.all(on_a_lane), "a photo off the lanes"
    triggers = flight.of_type("CAMERA_TRIGGER")
    feedback = flight.of_type("CAMERA_FEEDBACK")
    assert [m.seq for m in triggers] == list(range(len(photos)))
    assert [m.img_idx for m in feedback] == list(range(1, len(photos) + 1))
    assert np.all(np.diff([m.time_usec for m in triggers]) > 0)
    # the attitude is the plane's: wings about level, heading along the lanes
    assert all(abs(m.roll) < 15.0 for m in feedback)


def touchdown(flight: Flight) -> tuple[float, float]:
    """(along, across) of the first touchdown after the landing approach, in metres from the
    NAV_LAND point along the final approach (from the item before it)."""
    items = flight.mission.items
    land = next(it for it in items if it.command == CMD_LAND)
    before = [it for it in items[:land.seq] if it.x != 0 or it.y != 0]
    p = np.array(flight.ned(land))
    o = np.array(flight.ned(before[-1]))
    u = (p - o) / np.linalg.norm(p - o)
    airborne = np.flatnonzero(flight.track[:, 6] < 0.5)
    row = flight.track[airborne[-1] + 1]
    rel = row[1:3] - p
    return float(rel @ u), float(rel @ np.array([-u[1], u[0]]))


def test_parcel_f_lanes(parcel_f: Flight) -> None:
    check_lanes(parcel_f, 2)


def test_parcel_f_photos(parcel_f: Flight) -> None:
    check_photos(parcel_f)


def test_parcel_f_lands_on_the_contour_at_home(parcel_f: Flight) -> None:
    along, across = touchdown(parcel_f)
    print(f"touchdown {along:.1f} m along, {across:.1f} m across the NAV_LAND point")
    assert math.hypot(along, across) < 30.0
    assert not parcel_f.ap.armed and not parcel_f.ap.crashed
    assert parcel_f.ap.vehicle.on_ground


def test_six_lanes(six_lanes: Flight) -> None:
    check_lanes(six_lanes, 6)
    check_photos(six_lanes)
    along, across = touchdown(six_lanes)
    print(f"touchdown {along:.1f} m along, {across:.1f} m across the NAV_LAND point")
    assert math.hypot(along, across) < 30.0 and not six_lanes.ap.armed


def test_the_camera_command_and_its_stop() -> None:
    """DO_SET_CAM_TRIGG_DIST as a command: photos by ground distance from where it started,
    one at once with param3 1, and none after distance 0."""
    ap = make(VehicleKind.ROVER4WS, Flavour.ARDUPILOT, null=True)
    assert of_type(command(ap, 206, 2.0, 0, 1), "COMMAND_ACK")[0].result == 0
    out = of_type(ap.step(), "CAMERA_FEEDBACK") + of_type(ap.step(), "CAMERA_FEEDBACK")
    assert ap.camera.photos == 1  # the immediate one, standing still
    for north in np.arange(0.1, 7.05, 0.1):
        ap.vehicle.x[0] = north
        out += of_type(ap.step(), "CAMERA_FEEDBACK")
    frame = ap.terrain.frame
    norths = [frame.from_geodetic(m.lat / 1e7, m.lng / 1e7)[0] for m in out]
    np.testing.assert_allclose(norths, [2.0, 4.0, 6.0], atol=0.1)  # every 2 m of ground
    assert of_type(command(ap, 206, 0.0), "COMMAND_ACK")[0].result == 0
    for north in np.arange(7.1, 12.0, 0.1):
        ap.vehicle.x[0] = north
        assert not of_type(ap.step(), "CAMERA_FEEDBACK")
    for bad in ((-1.0,), (math.nan,), (5.0, 0, 2)):
        acked = of_type(command(ap, 206, *bad), "COMMAND_ACK")[0]
        assert acked.result == 2  # MAV_RESULT_DENIED


def test_the_survey_files_are_the_contract(tmp_path: Path) -> None:
    """What the survey tests fly: the contract's command line, its camera items."""
    mission = read_waypoints(survey(tmp_path, "--height-m", "150", "--terrain", "parcel-f"))
    cameras = [it for it in mission.items if it.command == 206]
    assert [it.param1 for it in cameras] == [15.0, 0.0, 15.0, 0.0]
    assert [it.param3 for it in cameras] == [1.0, 0.0, 1.0, 0.0]
