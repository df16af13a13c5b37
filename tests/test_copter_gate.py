"""The quadrotor holds short of a headland its gate refuses (issue 11 §1.3), closed loop in
lockstep against the `sitl` command, judged on the SITL's own recorded track.

The companion runs as its own process (this file run as a script: `companion run`'s copter job
with a scripted `HeadlandGate` in place of --headlands' client) flying a two-lane work order of
the angle_37 map; the gate refuses each headland for a stated time of the vehicle's (simulated)
clock after it was asked for: the end headland (the turn) for 20 s, the start headland (home's:
the take-off and the landing) for 3 s. On the recorded track: never inside the refused headland
(grown by the job's margin) before the grant, stopped just short of it while refused, on again
after; released once left; the flight finishes with the usual height and clearance bounds."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from contextlib import AbstractAsyncContextManager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import shapely
from copter_coop_support import (
    CoopFlight,
    LaneRun,
    fly_against_sitl,
    lanes_flown,
    sitl_ground_track,
    work_file,
)
from planning_maps import map_dir

from companion.control.copter_metrics import flight_metrics
from companion.control.copter_mpc import design_copter
from companion.coop.gate import HeadlandGate
from companion.guidance.copter_reference import CopterReferenceSettings
from companion.jobs.copter_gate import GateSettings
from companion.jobs.copter_plan import home_beside_first_lane, plan_copter_flight
from companion.planning.cooccupancy import inside_intervals
from companion.planning.cooperative import HeadlandKey, read_headlands
from companion.planning.mapdata import load_map
from companion.vehicle import Vehicle

ORDER: list[LaneRun] = [((0, 1), "start"), ((0, 0), "end")]
REFUSE_S = {(0, "end"): 20.0, (0, "start"): 3.0}
MARGIN_M = GateSettings().margin_m


class ScriptedGate:
    """Refuses headland h for `refuse_s[h]` of the vehicle's time after each request of it;
    logs every call with that time."""

    def __init__(self, refuse_s: dict[HeadlandKey, float], vehicle: Vehicle) -> None:
        self.refuse_s = refuse_s
        self.vehicle = vehicle
        self.asked_at: dict[HeadlandKey, float] = {}
        self.log: list[dict[str, Any]] = []

    def now_s(self) -> float:
        msg = self.vehicle.latest("ODOMETRY")
        return 0.0 if msg is None else float(msg.time_usec) / 1e6

    def request(self, headland: HeadlandKey) -> None:
        if headland not in self.asked_at:
            self.asked_at[headland] = self.now_s()
            self._note("request", headland)

    def granted(self, headland: HeadlandKey) -> bool:
        asked = self.asked_at.get(headland)
        ok = asked is not None and self.now_s() >= asked + self.refuse_s.get(headland, 0.0)
        if ok and not (self.log and self.log[-1]["what"] == "granted"
                       and tuple(self.log[-1]["headland"]) == headland):
            self._note("granted", headland)
        return ok

    def release(self, headland: HeadlandKey) -> None:
        self.asked_at.pop(headland, None)
        self._note("release", headland)

    def _note(self, what: str, headland: HeadlandKey) -> None:
        self.log.append({"what": what, "headland": list(headland), "time_s": self.now_s()})


def companion_main(argv: list[str]) -> int:
    """`python tests/test_copter_gate.py LOG REFUSE_JSON <companion run arguments>`."""
    from companion.config import resolve_args
    from companion.jobs.copter_run import run_copter_map
    from companion.run import add_run_command

    log_path, refuse = Path(argv[0]), json.loads(argv[1])
    refuse_s = {(int(k.split(":")[0]), k.split(":")[1]): float(v) for k, v in refuse.items()}
    parser = argparse.ArgumentParser(prog="companion")
    add_run_command(parser.add_subparsers())
    args = parser.parse_args(["run", *argv[2:]])
    resolve_args(args)  # the defaults in place, as `companion run` does (companion.config)
    gates: list[ScriptedGate] = []

    def open_gate(vehicle: Vehicle) -> AbstractAsyncContextManager[HeadlandGate]:
        gates.append(ScriptedGate(refuse_s, vehicle))
        return contextlib.nullcontext(gates[-1])

    status = run_copter_map(args, open_gate=open_gate)
    log_path.write_text(json.dumps(gates[0].log if gates else []))
    return status


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> tuple[CoopFlight, list[dict[str, Any]]]:
    folder = map_dir("angle_37")
    base = tmp_path_factory.mktemp("copter-gate")
    work = work_file(base, ORDER)
    home = home_beside_first_lane(folder, None, order=ORDER)
    out = base / "out"
    log = base / "gate.json"
    refuse = {f"{p}:{s}": v for (p, s), v in REFUSE_S.items()}
    command = [sys.executable, str(Path(__file__).resolve()), str(log), json.dumps(refuse),
               "--vehicle", "copter", "--connect", "udpin:127.0.0.1:0", "--map", str(folder),
               "--work", str(work), "--return-agl-m", "3.4", "--timeout", "60", "--out",
               str(out)]
    flight = fly_against_sitl(command, folder, out, home, seed=12)
    assert flight.status == 0, flight.stderr
    return flight, json.loads(log.read_text())


def _calls(log: list[dict[str, Any]], what: str, headland: HeadlandKey) -> list[float]:
    return [float(c["time_s"]) for c in log if c["what"] == what
            and tuple(c["headland"]) == headland]


def test_it_hovers_short_of_the_refused_headland_then_goes_on(
        flown: tuple[CoopFlight, list[dict[str, Any]]]) -> None:
    flight, log = flown
    folder = map_dir("angle_37")
    track = sitl_ground_track(flight, folder)
    assert lanes_flown(track, folder) == ORDER
    area = {h.key: h.area for h in read_headlands(load_map(folder))}[(0, "end")]
    (asked,) = _calls(log, "request", (0, "end"))
    granted = _calls(log, "granted", (0, "end"))[0]
    assert granted >= asked + REFUSE_S[(0, "end")] - 1e-6
    visits = inside_intervals(track, area, MARGIN_M)
    assert visits, "never went into the end headland"
    # never inside while refused; in within a few seconds of the grant (re-accelerating)
    assert visits[0][0] >= granted
    assert visits[0][0] - granted < 6.0
    # asked for well before it got there
    assert asked < visits[0][0] - REFUSE_S[(0, "end")]
    # hovering, just short of it, for the last seconds of the refusal
    t = track.t_s
    hover = (t >= granted - 5.0) & (t <= granted - 0.1)
    assert np.count_nonzero(hover) >= 10
    speed = np.hypot(np.diff(track.x_m), np.diff(track.y_m)) / np.maximum(np.diff(t), 1e-9)
    assert np.max(speed[hover[:-1]]) < 0.2
    grown = area.buffer(MARGIN_M)
    gap = shapely.distance(grown, shapely.points(track.x_m[hover], track.y_m[hover]))
    assert np.all(gap > 0.3) and np.all(gap < 3.0)
    # released once the track had left it (in the next lane)
    (released,) = _calls(log, "release", (0, "end"))
    assert visits[0][1] <= released + 0.1 and released - visits[0][1] < 5.0


def test_take_off_waits_on_the_ground_for_the_home_headland(
        flown: tuple[CoopFlight, list[dict[str, Any]]]) -> None:
    flight, log = flown
    asked = _calls(log, "request", (0, "start"))
    granted = _calls(log, "granted", (0, "start"))
    assert len(asked) == 2 and len(granted) == 2  # the take-off, then the landing
    steps = np.load(flight.out / "flight.npz")
    t, down = steps["time_s"], steps["states"][:, 2]
    before = t < granted[0] - 0.1
    assert np.count_nonzero(before) >= 100  # ~3 s of steps on the ground
    assert np.max(-down[before]) < 0.1
    assert granted[0] >= asked[0] + REFUSE_S[(0, "start")] - 1e-6
    events = flight.metrics["flight"]["gate"]
    assert [e["what"] for e in events if (e["parcel"], e["side"]) == (0, "end")] == \
        ["request", "hold", "go", "release"]
    assert flight.metrics["flight"]["held_s"] >= REFUSE_S[(0, "end")] - 5.0


def test_it_finishes_with_the_usual_bounds(
        flown: tuple[CoopFlight, list[dict[str, Any]]]) -> None:
    flight, _ = flown
    folder = map_dir("angle_37")
    home = home_beside_first_lane(folder, None, order=ORDER)
    plan = plan_copter_flight(folder, home, None,
                              CopterReferenceSettings(return_height_agl_m=3.4), ORDER)
    steps = np.load(flight.out / "flight.npz")
    m = flight_metrics(steps["states"], steps["inputs"], steps["reference_index"],
                       plan.reference, plan.rows, plan.ground, design_copter())
    assert m.lane_height_error_max_m <= 0.15  # the hovers in the lanes included
    assert m.min_row_distance_m >= 1.0
    assert m.return_min_clearance_m is not None and m.return_min_clearance_m >= 1.0
    assert m.landing_distance_m <= 0.5
    assert m.input_limit_ratio_max <= 1.0 + 1e-9
    assert "2 lane(s) flown, back home and landed" in flight.stdout


if __name__ == "__main__":
    sys.exit(companion_main(sys.argv[1:]))
