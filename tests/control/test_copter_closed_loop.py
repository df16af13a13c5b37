"""The quadrotor's MPC flying the vineyard on the companion's own nonlinear model (lockstep,
seeded): the nominal model in still air, and the model perturbed — mass ±10 %, inertia
±10 %, a 50 ms motor lag the controller's model lacks — in a 2 m/s wind with turbulence.
Judged on the flown track: 1.5 m ± 0.15 m above the terrain and 3 m/s ± 10 % on the lanes,
≥ 1 m from the row axes below canopy top + 1 m, inputs within their limits, a return that
clears the canopy, landing within 0.5 m of home, and more control effort in the turns than
on the lanes (the paper's Fig. 21)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.control import (
    CopterController,
    CopterDesign,
    CopterPlanSource,
    QuadrotorParams,
    QuadrotorPlant,
)
from companion.control.closed_loop import BoundedWind
from companion.control.copter_loop import CopterTrack, fly_copter
from companion.control.copter_metrics import CopterFlightMetrics, flight_metrics
from companion.guidance import CopterReference
from companion.guidance.synthetic import SyntheticVineyard

DT = 0.02
# (mass scale, inertia scale, motor lag s, mean wind m/s, seed)
PLANTS = [(1.0, 1.0, 0.0, 0.0, 0), (1.1, 1.1, 0.05, 2.0, 1), (0.9, 0.9, 0.05, 2.0, 2),
          (1.1, 0.9, 0.05, 2.0, 3), (0.9, 1.1, 0.05, 2.0, 4)]


def _wind(steps: int, mean_m_s: float, seed: int) -> np.ndarray:
    """A steady wind from a fixed direction (0.6 rad: from south-south-west, across the
    rows) plus the bounded Gauss-Markov turbulence of ±1 m/s horizontal, ±0.3 m/s vertical
    (τ = 2 s)."""
    gusts = BoundedWind(1.0, 0.3, 2.0).sequence(steps, DT, np.random.default_rng(seed))
    return gusts + mean_m_s * np.array([math.cos(0.6), math.sin(0.6), 0.0])


def _fly(design: CopterDesign, reference: CopterReference, mass: float, inertia: float,
         lag_s: float, wind_m_s: float, seed: int) -> CopterTrack:
    controller = CopterController(design, reference.trajectory)
    plant = QuadrotorPlant(QuadrotorParams().scaled(mass, inertia), motor_time_constant_s=lag_s)
    steps = reference.trajectory.samples
    x0 = np.zeros(12)
    x0[:3] = reference.trajectory.position_ned_m[0]  # on the ground at home, at rest
    return fly_copter(controller, plant, x0, steps, _wind(steps, wind_m_s, seed))


@pytest.fixture(scope="module", params=PLANTS, ids=lambda p: f"m{p[0]}-J{p[1]}-w{p[3]}")
def flight(request: pytest.FixtureRequest, copter_design: CopterDesign,
           vineyard_reference: CopterReference, vineyard: SyntheticVineyard
           ) -> tuple[CopterTrack, CopterFlightMetrics]:
    track = _fly(copter_design, vineyard_reference, *request.param)
    metrics = flight_metrics(track.states, track.inputs, track.reference_index,
                             vineyard_reference, vineyard.rows, vineyard.ground, copter_design)
    return track, metrics


def test_lanes_at_height_and_speed(flight: tuple[CopterTrack, CopterFlightMetrics]) -> None:
    _track, m = flight
    assert m.lane_steps > 1000  # three 30 m lanes at 3 m/s: ~30 s of the flight
    assert m.lane_height_error_max_m <= 0.15
    assert m.lane_speed_min_m_s >= 2.7 and m.lane_speed_max_m_s <= 3.3
    assert m.lane_cross_track_max_m <= 0.25  # the 10 % bound: 1 m from the rows


def test_clear_of_the_rows_and_home_again(flight: tuple[CopterTrack, CopterFlightMetrics]
                                          ) -> None:
    _track, m = flight
    assert m.min_row_distance_m >= 1.0
    assert m.return_min_clearance_m is not None and m.return_min_clearance_m >= 1.0
    assert m.landing_distance_m <= 0.5
    assert abs(m.final_height_agl_m) <= 0.05  # on the ground


def test_inputs_within_limits_and_a_qp_solution_every_step(
        flight: tuple[CopterTrack, CopterFlightMetrics], copter_design: CopterDesign) -> None:
    track, m = flight
    assert m.input_limit_ratio_max <= 1.0 + 1e-9
    assert m.motor_thrust_min_n >= copter_design.motor_lower_n - 1e-6
    assert m.motor_thrust_max_n <= copter_design.motor_upper_n + 1e-6
    assert all(p is CopterPlanSource.QP for p in track.plans)


def test_turns_take_more_control_effort(flight: tuple[CopterTrack, CopterFlightMetrics]
                                        ) -> None:
    """Fig. 21: "a higher control demand was required during the turning phase" — measured
    (ratios of 11-170 on these flights)."""
    _track, m = flight
    assert m.effort_turns.steps > 100
    assert m.effort_turns.torque_rms >= 3.0 * m.effort_lanes.torque_rms
    assert m.effort_turns.thrust_rate_rms_n_s >= 3.0 * m.effort_lanes.thrust_rate_rms_n_s
