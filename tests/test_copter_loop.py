"""The quadrotor's in-row flight, closed loop: `companion run --vehicle copter --map` (the
companion's MPC) against the `sitl` command in lockstep (seeded), judged on the SITL's own
recorded .tlog (pymavlink): 1.5 m +- 0.15 m above the terrain and 3 m/s +- 10 % on the lanes,
>= 1 m from the row axes everywhere below canopy top + 1 m, the wrench within its limits, the
return over the canopy, landed within 0.5 m of home, and more control effort in the turns than
on the lanes (the paper's Fig. 21). Parcel F (its first three lanes: the return crosses the
vineyard) in still air and in a 2 m/s wind, rows at 37 degrees (another map layout) in the
wind; PX4's actuator path, and ArduPilot's attitude path in still air and in the wind."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from copter_flight_support import Flight, SitlTrack, fly, home_beside_first_lane, launch, sitl_track
from planning_maps import map_dir

from companion.control.copter_metrics import CopterFlightMetrics, flight_metrics
from companion.control.copter_mpc import design_copter
from companion.guidance.copter_reference import CopterPhase
from companion.planning.copter import CopterProfile
from mission_io import quadrotor as contract

# (map, autopilot, lanes, mean wind m/s, seed)
CASES = {
    "parcel_f-px4-still": ("parcel_f", "px4", 3, 0.0, 3),
    "parcel_f-px4-wind": ("parcel_f", "px4", 3, 2.0, 4),
    "angle_37-px4-wind": ("angle_37", "px4", 3, 2.0, 5),
    "angle_37-ardupilot-still": ("angle_37", "ardupilot", 2, 0.0, 6),
    "parcel_f-ardupilot-wind": ("parcel_f", "ardupilot", 3, 2.0, 7),
}


@pytest.fixture(scope="module", params=list(CASES))
def flown(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
          ) -> tuple[Flight, SitlTrack, CopterFlightMetrics]:
    name, autopilot, lanes, wind, seed = CASES[request.param]
    out = tmp_path_factory.mktemp("copter") / request.param
    flight = fly(map_dir(name), out, autopilot, lanes, wind_m_s=wind, seed=seed)
    assert flight.status == 0, flight.stderr
    track = sitl_track(flight)
    plan = flight.plan
    metrics = flight_metrics(track.states, track.inputs, track.reference_index,
                             plan.reference, plan.rows, plan.ground, design_copter())
    return flight, track, metrics


def test_it_lands_at_home_disarmed_with_every_state_answered(
        flown: tuple[Flight, SitlTrack, CopterFlightMetrics]) -> None:
    flight, track, m = flown
    assert "back home and landed" in flight.stdout and "disarmed" in flight.stdout
    metrics = flight.metrics
    states = metrics["states"]
    assert states["received"] == states["answered"] and states["commanded"] > 2000
    assert metrics["misses"] == {"superseded": 0, "gaps": 0}
    assert metrics["mode_changes"][-1]["armed"] is False
    last = track.all_states[-1]
    assert np.hypot(last[0], last[1]) <= 0.5  # the SITL's last state: at home
    assert abs(last[2]) < 0.2  # on the ground (home is the frame's origin)
    assert m.landing_distance_m <= 0.5


def test_lanes_at_1_5_m_above_the_terrain_and_3_m_s(
        flown: tuple[Flight, SitlTrack, CopterFlightMetrics]) -> None:
    flight, track, m = flown
    lanes = len(flight.plan.route.passes)
    assert m.lane_steps * 0.02 > 0.8 * lanes * 30.0 / 3.0  # every lane (rows >= 30 m)
    assert m.lane_height_error_max_m <= 0.15
    # the height above the DEM itself (not only against the reference's)
    plan = flight.plan
    # the controller holds the last sample past the end (as flight_metrics, clipped)
    k = np.clip(track.reference_index, 0, plan.reference.phase.size - 1)
    lane = plan.reference.phase[k] == int(CopterPhase.LANE)
    agl = (plan.reference.origin_alt_m - track.states[lane, 2]
           - plan.ground(track.states[lane, 0], track.states[lane, 1]))
    beside = _beside_rows(flight, track)[lane]
    assert np.max(np.abs(agl[beside] - 1.5)) <= 0.15
    assert m.lane_speed_min_m_s >= 2.7 and m.lane_speed_max_m_s <= 3.3


def _beside_rows(flight: Flight, track: SitlTrack) -> np.ndarray:
    beside = np.zeros(track.states.shape[0], dtype=bool)
    for row in flight.plan.rows:
        d, _, b = row.project(track.states[:, 0], track.states[:, 1])
        beside |= b & (d <= 1.5)
    return beside


def test_a_metre_from_the_row_axes_and_the_return_over_the_canopy(
        flown: tuple[Flight, SitlTrack, CopterFlightMetrics]) -> None:
    flight, _, m = flown
    assert m.min_row_distance_m >= 1.0
    assert m.return_min_clearance_m is not None and m.return_min_clearance_m >= 1.0
    planned = flight.plan.reference.return_clearance
    assert planned is not None
    # an odd number of lanes ends across the block: the return overflies the rows
    assert planned.rows_overflown >= (1 if len(flight.plan.route.passes) % 2 else 0)


def test_thrust_and_torques_within_their_limits(
        flown: tuple[Flight, SitlTrack, CopterFlightMetrics]) -> None:
    flight, track, m = flown
    assert m.input_limit_ratio_max <= 1.0 + 1e-9
    design = design_copter()
    assert m.motor_thrust_min_n >= design.params.min_thrust_per_motor_n - 1e-6
    assert m.motor_thrust_max_n <= design.params.max_thrust_per_motor_n + 1e-6
    # what the SITL received, in the ranges of its message
    kinds = {s.get_type() for s in track.setpoints}
    if flight.metrics["flavour"] == "px4":
        assert kinds == {"SET_ACTUATOR_CONTROL_TARGET"}
        controls = np.array([s.controls[:4] for s in track.setpoints])
        assert np.all(np.abs(controls[:, :3]) <= 1.0)
        thrust = controls[:, 3]
    else:
        assert kinds == {"SET_ATTITUDE_TARGET"}
        q = np.array([s.q for s in track.setpoints])
        assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-3)  # ArduCopter's check
        thrust = np.array([s.thrust for s in track.setpoints])
    assert thrust.size > 2000 and np.all((thrust >= 0.0) & (thrust <= 1.0))
    # and back in newtons: within the four motors' range
    assert thrust.max() * contract.THRUST_FULL_SCALE_N <= 4 * design.params.max_thrust_per_motor_n


def test_the_turns_take_more_control_effort_than_the_lanes(
        flown: tuple[Flight, SitlTrack, CopterFlightMetrics]) -> None:
    """The paper's Fig. 21: the inputs move more in the headland turns."""
    _, _, m = flown
    assert m.effort_turns.steps > 100 and m.effort_lanes.steps > 500
    assert m.effort_turns.torque_rms > 2.0 * m.effort_lanes.torque_rms
    assert m.effort_turns.thrust_rate_rms_n_s > m.effort_lanes.thrust_rate_rms_n_s


def test_a_return_that_does_not_clear_is_exit_2_before_arming(tmp_path: Path) -> None:
    folder = map_dir("parcel_f")
    home = home_beside_first_lane(folder, CopterProfile(max_lanes=3))
    status, _, stderr, _, _ = launch(folder, tmp_path / "out", "px4", 3, home,
                                     return_agl_m=3.0)
    assert status == 2
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("companion run: ")
    assert "the return leg home at 3 m above the terrain passes" in lines[0]
    assert "it does from 3.3" in lines[0]
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["outcome"] == "aborted" and metrics["states"]["commanded"] == 0
    assert all(change["armed"] is False for change in metrics["mode_changes"])
