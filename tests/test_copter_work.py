"""`companion run --vehicle copter --map DIR --work FILE`: the quadrotor flies exactly the work
order's lanes, in its order, each entered from its side — read off the SITL's own recorded
track (lockstep, seeded) — with its usual bounds; a bad work order (or --headlands address)
is one line and exit 2, before anything is connected."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from copter_coop_support import (
    CoopFlight,
    LaneRun,
    fly_against_sitl,
    lanes_flown,
    sitl_ground_track,
    work_file,
)
from planning_maps import map_dir

from companion.cli import main
from companion.control.copter_metrics import flight_metrics
from companion.control.copter_mpc import design_copter
from companion.guidance.copter_reference import CopterReferenceSettings
from companion.jobs.copter_plan import home_beside_first_lane, plan_copter_flight
from companion.planning.copter import plan_copter_route
from companion.planning.errors import RouteError
from companion.planning.mapdata import load_map

# not the planner's order (it flies 0, 1, 2 from lane 0's start) nor its sides
ORDER: list[LaneRun] = [((0, 2), "end"), ((0, 0), "start"), ((0, 1), "end")]


def run_main(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    try:
        status = main(argv)
    except SystemExit as exc:  # argparse
        status = int(exc.code or 0)
    return status, capsys.readouterr().err


def test_the_planner_flies_the_order_given_and_refuses_a_crossing() -> None:
    m = load_map(map_dir("angle_37"))
    route = plan_copter_route(m, order=ORDER)
    assert [(ln.key, side) for ln, side in
            zip(route.passes, route.entry_sides, strict=True)] == ORDER
    assert [leg.kind for leg in route.legs].count("turn") >= 2  # through the headlands
    default = plan_copter_route(m)
    assert [ln.key for ln in default.passes][:3] != [k for k, _ in ORDER]
    with pytest.raises(RouteError, match="lane 0 of parcel 0 is entered from its end side, "
                                         "but lane 2 before it leaves by its start side"):
        plan_copter_route(m, order=[((0, 2), "end"), ((0, 0), "end")])
    with pytest.raises(RouteError, match="lane 99 of parcel 0 is not in the map"):
        plan_copter_route(m, order=[((0, 99), "start")])


@pytest.mark.parametrize(("content", "says"), [
    ('{"schema": "companion.work/1", "vehicle": "copter", "lanes": '
     '[{"parcel": 0, "lane": 42, "entry": "start"}]}',
     "lanes[0]: lane 42 of parcel 0 is not in the map"),
    ('{"schema": "companion.work/1", "vehicle": "rover", "lanes": '
     '[{"parcel": 0, "lane": 1, "entry": "start"}]}',
     "the work order is the rover's, not the copter's"),
    ('{"schema": "companion.work/1", "vehicle": "copter", "lanes": '
     '[{"parcel": 0, "lane": 1, "entry": "left"}]}', "entry side must be one of"),
    ('{"schema": "companion.work/1",\n "vehicle": "copter",,}', ":2: not JSON"),
])
def test_a_bad_work_order_is_one_line_and_exit_2(content: str, says: str, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "w.json"
    path.write_text(content)
    status, err = run_main(["run", "--vehicle", "copter", "--connect", "udpin:127.0.0.1:0",
                            "--map", str(map_dir("angle_37")), "--work", str(path)], capsys)
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("companion run: --work: ")
    assert says in lines[0] and str(path) in lines[0]


def test_a_bad_headlands_address_is_one_line_and_exit_2(
        capsys: pytest.CaptureFixture[str]) -> None:
    status, err = run_main(["run", "--vehicle", "copter", "--connect", "udpin:127.0.0.1:0",
                            "--map", str(map_dir("angle_37")), "--headlands",
                            "127.0.0.1"], capsys)
    assert status == 2
    assert err.strip() == "companion run: --headlands: expected HOST:PORT, got '127.0.0.1'"


def test_work_is_refused_by_the_mission_jobs(capsys: pytest.CaptureFixture[str],
                                             tmp_path: Path) -> None:
    status, err = run_main(["run", "--vehicle", "plane", "--connect", "udpin:127.0.0.1:0",
                            "--work", str(tmp_path / "w.json")], capsys)
    assert status == 2 and "--work is for the field work through --map" in err


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> CoopFlight:
    folder = map_dir("angle_37")
    base = tmp_path_factory.mktemp("copter-work")
    work = work_file(base, ORDER)
    home = home_beside_first_lane(folder, None, order=ORDER)
    out = base / "out"
    command = [sys.executable, "-m", "companion", "run", "--vehicle", "copter", "--connect",
               "udpin:127.0.0.1:0", "--map", str(folder), "--work", str(work),
               "--return-agl-m", "3.4", "--timeout", "60", "--out", str(out)]
    flight = fly_against_sitl(command, folder, out, home, seed=11)
    assert flight.status == 0, flight.stderr
    return flight


def test_the_work_order_is_flown_as_ordered_on_the_recorded_track(flown: CoopFlight) -> None:
    folder = map_dir("angle_37")
    track = sitl_ground_track(flown, folder)
    assert lanes_flown(track, folder) == ORDER
    metrics = flown.metrics
    assert metrics["work"]["lanes"][0] == {"parcel": 0, "lane": 2, "entry": "end"}
    assert metrics["flight"]["lane_order"] == [[p, n, s] for (p, n), s in ORDER]
    assert metrics["flight"]["held_s"] == 0.0  # alone in the field: never held
    assert "3 lane(s) flown, back home and landed" in flown.stdout


def test_with_the_usual_bounds(flown: CoopFlight) -> None:
    """Height above the terrain and speed on the lanes, the row axes, the return's clearance
    and the landing, from the companion's own steps (as test_copter_loop does)."""
    folder = map_dir("angle_37")
    home = home_beside_first_lane(folder, None, order=ORDER)
    plan = plan_copter_flight(folder, home, None,
                              CopterReferenceSettings(return_height_agl_m=3.4), ORDER)
    steps = np.load(flown.out / "flight.npz")
    m = flight_metrics(steps["states"], steps["inputs"], steps["reference_index"],
                       plan.reference, plan.rows, plan.ground, design_copter())
    assert m.lane_height_error_max_m <= 0.15
    assert m.lane_speed_min_m_s >= 2.7 and m.lane_speed_max_m_s <= 3.3
    assert m.min_row_distance_m >= 1.0
    assert m.return_min_clearance_m is not None and m.return_min_clearance_m >= 1.0
    assert m.landing_distance_m <= 0.5
    saved = json.loads((flown.out / "metrics.json").read_text())
    assert saved["outcome"] == "done"
