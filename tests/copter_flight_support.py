"""Helpers for the quadrotor's map-folder flights: a home beside the route's first lane (where
an operator would put the quadrotor down: in the headland, a few metres out of the lane's
mouth) and a plan from it."""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink import mavutil

from companion.guidance.copter_reference import CopterReferenceSettings
from companion.jobs.copter import state_vector
from companion.jobs.copter_plan import CopterPlan, home_beside_first_lane, plan_copter_flight
from companion.planning.copter import CopterProfile
from companion.services.offboard import OdometryState
from mission_io.geo import GeoPoint
from sitl.process import run_with_peer


def plan_from_first_lane(folder: Path, max_lanes: int, return_agl_m: float) -> CopterPlan:
    profile = CopterProfile(max_lanes=max_lanes)
    return plan_copter_flight(folder, home_beside_first_lane(folder, profile), profile,
                              CopterReferenceSettings(return_height_agl_m=return_agl_m),
                              initial_yaw_rad=SITL_HOME_YAW_RAD)


ROOT = Path(__file__).resolve().parent.parent
#: the yaw the SITL's copter stands on at home (no heading in `--home`: north), where the
#: companion's reference starts
SITL_HOME_YAW_RAD = 0.0
DT_S = 0.02


@dataclass(frozen=True, eq=False)
class Flight:
    """One `companion run --vehicle copter --map` flight against the `sitl` command in
    lockstep, and what it recorded: the companion's outputs and the SITL's own .tlog."""

    status: int
    stdout: str
    stderr: str
    out: Path
    sitl_tlog: Path
    plan: CopterPlan
    wall_s: float
    cpu_s: float  # of both processes (children's user + system time)

    @property
    def metrics(self) -> dict[str, Any]:
        return dict(json.loads((self.out / "metrics.json").read_text()))


def launch(folder: Path, out: Path, autopilot: str, lanes: int, home: GeoPoint, *,
           wind_m_s: float = 0.0, seed: int = 3, return_agl_m: float = 3.4,
           wind_from_deg: float = 200.0, turbulence_m_s: float = 0.3,
           sitl_params: tuple[tuple[str, float], ...] = ()
           ) -> tuple[int, str, str, float, float]:
    """The companion listening, the SITL (the map's DEM as its terrain, at `home`) sending
    to it in lockstep with `--record` (beside `out`); both to their end. With `wind_m_s`, a
    steady wind from `wind_from_deg` and `turbulence_m_s` of Dryden turbulence;
    `sitl_params` as the SITL's `--param NAME=VALUE` (e.g. SIM_MASS_SCALE: the plant the
    companion's model does not know). Returns the exit status, stdout, stderr, wall and CPU
    seconds (both processes)."""
    tlog = out.with_suffix(".sitl.tlog")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.monotonic()

    def sitl(port: int) -> list[str]:
        command = [sys.executable, "-m", "sitl", "--vehicle", "copter", "--autopilot",
                   autopilot, "--connect", f"udpout:127.0.0.1:{port}", "--lockstep",
                   "--seed", str(seed), "--terrain", str(folder / "dem.tif"),
                   "--home", f"{home.lat_deg!r},{home.lon_deg!r}", "--record", str(tlog)]
        if wind_m_s > 0:
            command += ["--wind", f"{wind_m_s:g},{wind_from_deg:g}", "--turbulence",
                        f"{turbulence_m_s:g}"]
        for name, value in sitl_params:
            command += ["--param", f"{name}={value!r}"]
        return command

    run = run_with_peer(
        [sys.executable, "-m", "companion", "run", "--vehicle", "copter", "--connect",
         "udpin:127.0.0.1:0", "--map", str(folder), "--lanes", str(lanes), "--return-agl-m",
         str(return_agl_m), "--timeout", "60", "--out", str(out)],
        sitl, timeout_s=900.0, listen_timeout_s=120.0, cwd=ROOT, peer_stderr=subprocess.PIPE,
        peer_stop_s=30.0)
    wall = time.monotonic() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return run.status, run.stdout.decode(), run.stderr.decode(), wall, cpu


def fly(folder: Path, out: Path, autopilot: str, lanes: int, *, wind_m_s: float = 0.0,
        seed: int = 3, return_agl_m: float = 3.4, wind_from_deg: float = 200.0,
        turbulence_m_s: float = 0.3, sitl_params: tuple[tuple[str, float], ...] = ()
        ) -> Flight:
    """`launch` from a home beside the first lane, with the plan the companion flies."""
    profile = CopterProfile(max_lanes=lanes)
    home = home_beside_first_lane(folder, profile)
    plan = plan_copter_flight(folder, home, profile,
                              CopterReferenceSettings(return_height_agl_m=return_agl_m),
                              initial_yaw_rad=SITL_HOME_YAW_RAD)
    status, stdout, stderr, wall, cpu = launch(folder, out, autopilot, lanes, home,
                                               wind_m_s=wind_m_s, seed=seed,
                                               return_agl_m=return_agl_m,
                                               wind_from_deg=wind_from_deg,
                                               turbulence_m_s=turbulence_m_s,
                                               sitl_params=sitl_params)
    return Flight(status, stdout, stderr, out, out.with_suffix(".sitl.tlog"), plan, wall, cpu)


@dataclass(frozen=True, eq=False)
class SitlTrack:
    """The SITL's record of the commanded part of the flight: its ODOMETRY as 12-states, the
    reference sample each was tracked against, the wrench the companion answered it with, and
    every setpoint message the SITL received."""

    times_s: np.ndarray
    states: np.ndarray
    reference_index: np.ndarray
    inputs: np.ndarray
    setpoints: list[Any]
    all_states: np.ndarray  # every ODOMETRY, commanded or not (to the end of the record)


def sitl_track(flight: Flight) -> SitlTrack:
    steps = np.load(flight.out / "flight.npz")
    t_cmd = steps["time_s"]
    log = mavutil.mavlink_connection(str(flight.sitl_tlog))
    times, states, setpoints = [], [], []
    while (msg := log.recv_match(type=["ODOMETRY", "SET_ACTUATOR_CONTROL_TARGET",
                                       "SET_ATTITUDE_TARGET"])) is not None:
        if msg.get_type() == "ODOMETRY":
            times.append(msg.time_usec / 1e6)
            states.append(state_vector(OdometryState.from_message(msg)))
        else:
            setpoints.append(msg)
    t = np.array(times)
    x = np.array(states)
    inside = (t >= t_cmd[0] - 1e-6) & (t <= t_cmd[-1] + 1e-6)
    # the companion's step for each state (same time stamps: lockstep answers every state)
    at = np.clip(np.searchsorted(t_cmd, t[inside] - 1e-6), 0, t_cmd.size - 1)
    assert np.allclose(t_cmd[at], t[inside], atol=1e-6)
    return SitlTrack(t[inside], x[inside], steps["reference_index"][at], steps["inputs"][at],
                     setpoints, x)
