"""The rover job's parts without a simulator: the map CRS <-> local NED conversions, the route
file, the MAVLink interface (feedback, state, command, the equal-speed baseline), the slip
log, and `companion run --vehicle rover4ws`'s bad input (one line, exit 2)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from planning_maps import map_dir as layout_map
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pyproj import CRS, Geod, Transformer

from companion.cli import main
from companion.control.rover import RoverController
from companion.control.rover_closed_loop import lane, reference_from_sections
from companion.jobs.rover import SLIP_NAMES, RoverJobSettings, _SlipLog, lanes_driven
from companion.jobs.rover_frames import MapFrames, local_origin, yaw_from_theta
from companion.jobs.rover_link import (
    STEP_COLUMNS,
    RoverFeedback,
    RoverLinkController,
    RoverLinkError,
    rover_state,
)
from companion.jobs.rover_route import RouteFileError, RoverRoute
from companion.services.offboard import OdometryState
from mission_io.geo import LocalFrame
from mission_io.rover4ws import STEER_FULL_SCALE_RAD, Rover4wsCommand

UTM32 = CRS.from_epsg(32632)
HOME = (44.6154, 7.9252)  # Parcel F
_TO_LONLAT = Transformer.from_crs(UTM32, CRS.from_epsg(4326), always_xy=True)
_FROM_LONLAT = Transformer.from_crs(CRS.from_epsg(4326), UTM32, always_xy=True)


def _frames() -> MapFrames:
    return MapFrames(UTM32, LocalFrame(*HOME))


def test_map_points_reach_the_local_frame_through_lat_lon() -> None:
    """UTM -> local NED agrees with the repository's one local frame (LocalFrame's own formula
    on the lat/lon pyproj gives) to 1e-6 m up to 500 m from home, and comes back exactly; the
    two differ from a plain offset by decimetres there (UTM's scale, the sphere)."""
    f = _frames()
    hx, hy = _FROM_LONLAT.transform(HOME[1], HOME[0])
    rng = np.random.default_rng(3)
    x = hx + rng.uniform(-500.0, 500.0, 50)
    y = hy + rng.uniform(-500.0, 500.0, 50)
    east, north = f.local_from_map(x, y)
    lon, lat = _TO_LONLAT.transform(x, y)
    for e, n, la, lo in zip(east, north, lat, lon, strict=True):
        n_ref, e_ref = f.frame.from_geodetic(float(la), float(lo))
        assert (e, n) == pytest.approx((e_ref, n_ref), abs=1e-6)
    bx, by = f.map_from_local(east, north)
    assert np.abs(bx - x).max() < 1e-6 and np.abs(by - y).max() < 1e-6
    offset_error = np.hypot(east - (x - hx), north - (y - hy))
    assert offset_error.max() > 0.1  # why a plain shift would not do


def test_headings_turn_by_the_meridian_convergence() -> None:
    """Grid north is ~0.75 deg west of true north at Parcel F (UTM 32N, 1.1 deg west of its
    central meridian): a map heading along grid north is that much counter-clockwise of local
    north, as the ellipsoid's geodesic azimuth between two points 100 m apart says (to 0.01
    deg: the local frame is PX4's sphere, whose east metres are 0.28 % short of its north
    ones here, which turns a 0.75 deg direction by 0.002 deg); and back."""
    f = _frames()
    hx, hy = _FROM_LONLAT.transform(HOME[1], HOME[0])
    theta = f.local_heading(np.array([hx]), np.array([hy]), np.array([math.pi / 2]))
    lon, lat = _TO_LONLAT.transform(np.array([hx, hx]), np.array([hy, hy + 100.0]))
    azimuth, _, _ = Geod(ellps="WGS84").inv(lon[0], lat[0], lon[1], lat[1])
    assert math.degrees(math.pi / 2 - float(theta[0])) == pytest.approx(azimuth, abs=0.01)
    assert azimuth == pytest.approx(-0.75, abs=0.02)
    back = f.map_heading(np.array([0.0]), np.array([0.0]), theta)
    assert float(back[0]) == pytest.approx(math.pi / 2, abs=1e-9)
    # unwrapped columns stay unwrapped
    many = f.local_heading(np.full(3, hx), np.full(3, hy), np.array([10.0, 10.1, 10.2]))
    assert np.abs(many - np.array([10.0, 10.1, 10.2])).max() < 0.02


def test_the_local_origin_puts_home_where_home_position_says() -> None:
    frame = local_origin(HOME[0], HOME[1], 12.0, -30.0)
    assert frame.from_geodetic(*HOME) == pytest.approx((12.0, -30.0), abs=1e-3)
    assert local_origin(HOME[0], HOME[1], 0.0, 0.0) == LocalFrame(*HOME)
    assert yaw_from_theta(math.pi / 2) == pytest.approx(0.0)
    assert yaw_from_theta(0.0) == pytest.approx(math.pi / 2)


def _route_json(n_lane: int = 40) -> dict[str, Any]:
    """A route as `companion plan` writes it: a 4 m transit, a lane, a turn, a lane."""
    x0, y0 = 414700.0, 4940780.0
    pts: list[tuple[float, float, float, float]] = []
    for i in range(5):  # transit, northwards
        pts.append((x0, y0 - 4.0 + i, math.pi / 2, 0.5))
    for i in range(1, n_lane):  # lane east
        pts.append((x0 + i, y0, 0.0, 1.2))
    for i in range(1, 10):  # a half circle of 1.5 m
        a = -math.pi / 2 + math.pi * i / 9
        pts.append((x0 + n_lane - 1 + 1.5 * math.cos(a), y0 + 1.5 + 1.5 * math.sin(a),
                    a + math.pi / 2, 0.8))
    for i in range(1, n_lane):  # lane back west
        pts.append((x0 + n_lane - 1 - i, y0 + 3.0, math.pi, 1.2))
    n = len(pts)
    i_lane1, i_turn, i_lane2 = 4, 4 + n_lane - 1, 4 + n_lane - 1 + 9
    ref = {"t_s": [float(i) for i in range(n)], "x_m": [p[0] for p in pts],
           "y_m": [p[1] for p in pts], "theta_rad": [p[2] for p in pts],
           "speed_m_s": [p[3] for p in pts], "curvature_1_m": [0.0] * n,
           "sideslip_rad": [0.0] * n}
    segments = [{"kind": "transit", "to_lane": 0, "i0": 0, "i1": i_lane1},
                {"kind": "lane", "parcel": 0, "lane": 0, "i0": i_lane1, "i1": i_turn},
                {"kind": "turn", "side": "end", "from_lane": 0, "to_lane": 1, "i0": i_turn,
                 "i1": i_lane2},
                {"kind": "lane", "parcel": 0, "lane": 1, "i0": i_lane2, "i1": n - 1}]
    return {"schema": "companion.planning.route/1", "vehicle": "rover4ws",
            "crs": "EPSG:32632", "segments": segments, "reference": ref, "length_m": 1.0}


def test_a_route_file_is_read_and_cut_to_its_first_lanes(tmp_path: Path) -> None:
    (tmp_path / "route.json").write_text(json.dumps(_route_json()))
    route = RoverRoute.load(tmp_path)
    assert [s.kind for s in route.segments] == ["transit", "lane", "turn", "lane"]
    assert [s.label for s in route.lanes] == ["lane 0", "lane 1"]
    one = route.first_lanes(1)
    assert one.size == route.lanes[0].i1 + 1
    assert [s.kind for s in one.segments] == ["transit", "lane"]
    assert one.speed_m_s[-1] == 0.0  # ramped to rest at the lane's end, at 0.5 m/s^2
    s = one.arc_length_m()
    assert np.all(one.speed_m_s <= np.sqrt(2 * 0.5 * (s[-1] - s)) + 1e-12)
    assert one.speed_m_s[5] == pytest.approx(1.2)
    assert route.first_lanes(2) is route
    with pytest.raises(RouteFileError, match="the first 3 lane"):
        route.first_lanes(3)


@pytest.mark.parametrize(("change", "says"), [
    (lambda d: d.update(schema="x/1"), "schema 'x/1'"),
    (lambda d: d["reference"]["x_m"].__setitem__(7, float("nan")), "reference.x_m[7] is not"),
    (lambda d: d["reference"]["t_s"].__setitem__(3, -1.0), "reference.t_s[3] goes back"),
    (lambda d: d["reference"].pop("theta_rad"), "reference.theta_rad: missing"),
    (lambda d: d["segments"][2].update(i0=d["segments"][2]["i0"] + 1), "segments[2]: starts"),
    (lambda d: d["segments"][1].update(kind="loop"), "segments[1].kind: 'loop'"),
    (lambda d: d["segments"][1].update(lane=None), "segments[1]: a lane without"),
    (lambda d: d.update(crs="EPSG:0"), "crs: unknown CRS"),
])
def test_a_bad_route_file_names_what_is_wrong(change: Any, says: str, tmp_path: Path) -> None:
    data = _route_json()
    change(data)
    (tmp_path / "route.json").write_text(json.dumps(data))
    with pytest.raises(RouteFileError) as err:
        RoverRoute.load(tmp_path)
    assert str(err.value).startswith(f"{tmp_path / 'route.json'}: ") and says in str(err.value)


def test_a_route_file_that_is_not_json_names_its_line(tmp_path: Path) -> None:
    (tmp_path / "route.json").write_text('{\n  "schema": \n}')
    with pytest.raises(RouteFileError, match=r"route.json: line 3: not JSON"):
        RoverRoute.load(tmp_path)


def _odometry(t_us: int, north: float, east: float, yaw: float, vx: float, vy: float = 0.0,
              pitch: float = 0.0, r: float = 0.0) -> OdometryState:
    cy, sy, cp, sp = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(pitch / 2), math.sin(
        pitch / 2)
    q = (cy * cp, -sy * sp, cy * sp, sy * cp)  # yaw then pitch (ZYX, roll 0)
    return OdometryState(t_us, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                         (north, east, 0.0), q, (vx, vy, 0.0), (0.0, 0.0, r))


def test_the_state_of_an_odometry() -> None:
    """ODOMETRY's NED/FRD in the controller's frame: x east, y north, theta = pi/2 - yaw,
    yaw rate counter-clockwise; the speed signed by the heading, horizontal on a slope."""
    s = rover_state(_odometry(2_000_000, 3.0, 4.0, math.radians(30.0), 1.0, r=0.2))
    assert (s.time_s, s.x_m, s.y_m) == (2.0, 4.0, 3.0)
    assert s.theta_rad == pytest.approx(math.radians(60.0))
    assert s.speed_m_s == pytest.approx(1.0) and s.yaw_rate_rad_s == -0.2
    assert rover_state(_odometry(0, 0, 0, 0.0, -0.5)).speed_m_s == pytest.approx(-0.5)
    # nose 14 deg up a slope: the body velocity has a vertical part, the speed is horizontal
    climb = rover_state(_odometry(0, 0, 0, 0.0, 1.0, pitch=math.radians(14.0)))
    assert climb.speed_m_s == pytest.approx(math.cos(math.radians(14.0)), abs=1e-9)
    assert climb.theta_rad == pytest.approx(math.pi / 2)


def _status(t_us: int, d_front_right: float, d_rear_right: float,
            wheels: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)) -> Any:
    c = Rover4wsCommand(d_front_right, d_rear_right, *wheels).to_controls()
    return mavlink.MAVLink_actuator_output_status_message(t_us, 63, c + [0.0] * 24)


def test_the_feedback_and_the_steering_carried_to_the_state() -> None:
    fb = RoverFeedback()
    fb.on_message(_status(1_000_000, 0.1, -0.1, (2.0, 2.0, 3.0, 3.0)))
    fb.on_message(_status(900_000, 0.3, 0.3))  # older: ignored
    assert (fb.delta_front_rad, fb.delta_rear_rad) == pytest.approx((-0.1, 0.1))  # + left
    assert fb.wheel_speeds_rad_s == pytest.approx((2.0, 2.0, 3.0, 3.0))
    fb.on_message(mavlink.MAVLink_wheel_distance_message(1_000_000, 4, [1, 2, 3, 4] + [0] * 12))
    assert fb.distances_m == (1.0, 2.0, 3.0, 4.0)
    ref = reference_from_sections(lane(10.0, 1.0))
    link = RoverLinkController(RoverController(ref), fb)
    df, dr, age = link.measured_steering(1_020_000)
    assert (df, dr, age) == pytest.approx((-0.1, 0.1, 0.02))  # no command sent yet
    link.step(_odometry(1_020_000, 0.0, 0.0, math.pi / 2, 0.0))
    # its first command: from the measured angles towards ~0 at 2 rad/s over one period
    cmd_f, cmd_r = link.log.column("delta_front_cmd_rad")[0], link.log.column(
        "delta_rear_cmd_rad")[0]
    assert (cmd_f, cmd_r) == pytest.approx((-0.06, 0.06), abs=1e-3)
    # 40 ms after the measurement the steering has slewed to that command (0.04 rad away)
    df, dr, _ = link.measured_steering(1_040_000)
    assert (df, dr) == pytest.approx((cmd_f, cmd_r), abs=1e-12)
    # 10 ms after it, halfway there at most: 2 rad/s x 10 ms
    fb.on_message(_status(1_040_000, 0.1, -0.1))
    df, _, _ = link.measured_steering(1_050_000)
    assert df == pytest.approx(-0.1 + 0.02, abs=1e-12)


def test_the_command_and_the_equal_speed_baseline() -> None:
    ref = reference_from_sections(lane(10.0, 1.0))
    for wheels in ("qp", "equal"):
        fb = RoverFeedback()
        fb.on_message(_status(0, 0.0, 0.0, (0.0, 0.0, 0.0, 0.0)))
        link = RoverLinkController(RoverController(ref), fb, wheels=wheels)
        msgs: list[Any] = []
        for k in range(60):  # 1.2 s at rest 2 m down the lane, heading east (yaw 90 deg)
            msgs = list(link.step(_odometry(k * 20_000, 0.0, 2.0, math.pi / 2, 0.0)))
        (msg,) = msgs
        assert msg.get_type() == "SET_ACTUATOR_CONTROL_TARGET" and msg.group_mlx == 0
        assert msg.time_usec == 59 * 20_000
        c = Rover4wsCommand.from_controls(msg.controls)
        assert abs(c.delta_front_rad) < STEER_FULL_SCALE_RAD
        omegas = (c.omega_fl_rad_s, c.omega_fr_rad_s, c.omega_rl_rad_s, c.omega_rr_rad_s)
        assert min(omegas) > 0.5
        if wheels == "equal":
            assert len(set(omegas)) == 1
        assert not link.done
        assert len(link.log) == 60 and link.log.array().shape == (60, len(STEP_COLUMNS))
    with pytest.raises(RoverLinkError, match="wheels must be one of qp, equal"):
        RoverLinkController(RoverController(ref), RoverFeedback(), wheels="skid")


def test_lanes_count_when_driven_end_to_end_on_the_line(tmp_path: Path) -> None:
    (tmp_path / "route.json").write_text(json.dumps(_route_json()))
    route = RoverRoute.load(tmp_path)
    s_all = route.arc_length_m()
    s_end = s_all[route.lanes[0].i1]
    rows = np.zeros((200, len(STEP_COLUMNS)))
    rows[:, STEP_COLUMNS.index("s_m")] = np.linspace(0.0, s_end + 1.0, 200)
    rows[:, STEP_COLUMNS.index("lateral_error_m")] = 0.02
    results = lanes_driven(route, s_all, rows, RoverJobSettings())
    assert [r.driven for r in results] == [True, False]
    assert "of" in results[1].reason
    rows[100, STEP_COLUMNS.index("lateral_error_m")] = 0.7
    assert not lanes_driven(route, s_all, rows, RoverJobSettings())[0].driven


def test_the_slip_log_groups_the_four_wheels_by_time() -> None:
    log = _SlipLog()
    for t_ms, base in ((100, 0.01), (200, 0.02)):
        for k, name in enumerate(SLIP_NAMES):
            log.on_message(mavlink.MAVLink_named_value_float_message(
                t_ms, name.encode(), base + k * 1e-3))
        log.on_message(mavlink.MAVLink_named_value_float_message(t_ms, b"SLIPA_FL", 9.0))
    log.on_message(mavlink.MAVLink_named_value_float_message(300, b"SLIP_FL", 1.0))  # partial
    rows = log.array()
    assert rows.shape == (2, 5)
    assert rows[0].tolist() == pytest.approx([0.1, 0.01, 0.011, 0.012, 0.013])


_WAYPOINTS = ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t44.6\t7.9\t0\t1\n"
              "1\t0\t3\t16\t0\t0\t0\t0\t44.61\t7.91\t0\t1\n")


@pytest.fixture(scope="module")
def small_map() -> Path:
    return layout_map("angle_37")


@pytest.mark.parametrize(("extra", "says"), [
    ([], "--vehicle rover4ws needs --map DIR"),
    (["--map", "/nonexistent"], "/nonexistent: no such map folder"),
    (["--map", "MAP", "--controller", "skid"], "--controller skid: the rover's are wheel-qp, "
                                               "equal-wheels"),
    (["--map", "MAP", "--mission", "x.waypoints"], "--mission: the rover's job drives a route"),
    (["--map", "MAP", "--lanes", "0"], "--lanes must be >= 1"),
    (["--map", "MAP", "--route", "/nonexistent"], "/nonexistent: cannot read"),
    (["--map", "MAP", "--route", "ROUTE", "--lanes", "3"], "--lanes 3: the route has 2 lanes"),
    (["--map", "MAP", "--route", "UTM33"], "its CRS EPSG:32633 is not the map's"),
    (["--map", "MAP", "--route", "NOMISSION"], "nomission/route.waypoints: cannot read"),
    (["--map", "MAP", "--route", "BADMISSION"], "badmission/route.waypoints:2:"),
])
def test_bad_rover_input_is_one_line_and_exit_2(extra: list[str], says: str, small_map: Path,
                                                tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "route").mkdir()
    (tmp_path / "route" / "route.json").write_text(json.dumps(_route_json()))
    (tmp_path / "utm33").mkdir()
    (tmp_path / "badmission").mkdir()
    (tmp_path / "badmission" / "route.json").write_text(json.dumps(_route_json()))
    (tmp_path / "utm33" / "route.json").write_text(json.dumps({**_route_json(),
                                                               "crs": "EPSG:32633"}))
    for name in ("route", "utm33", "badmission"):
        (tmp_path / name / "route.waypoints").write_text(_WAYPOINTS)
    (tmp_path / "nomission").mkdir()
    (tmp_path / "nomission" / "route.json").write_text(json.dumps(_route_json()))
    (tmp_path / "badmission" / "route.waypoints").write_text(
        "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\tnorth\t7.9\t0\t1\n")
    swap = {"MAP": str(small_map), "ROUTE": str(tmp_path / "route"),
            "UTM33": str(tmp_path / "utm33"), "NOMISSION": str(tmp_path / "nomission"),
            "BADMISSION": str(tmp_path / "badmission")}
    argv = ["run", "--vehicle", "rover4ws", "--connect", "udpout:127.0.0.1:9",
            *[swap.get(a, a) for a in extra]]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert says in err and len(err.strip().splitlines()) == 1, err
