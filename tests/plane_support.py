"""Helpers for the plane job's closed-loop tests: plan a Parcel F survey with `mission-io
survey`, fly it with `companion run` against the `sitl` command (two processes, lockstep), and
judge the flight on the SITL's OWN recording (`sitl --record`, read with pymavlink): its
states, the commands it received, its photos. Nothing here trusts the companion's metrics.

Frames: every position is the tests' own transverse Mercator about the mission's home
(`survey_support.LocalFrame`), from GLOBAL_POSITION_INT (10 Hz) and the photos' lat/lng; the
ground is `mission_io.terrain`'s parcel-f hillside, the one both the planner and the SITL use.
"""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink import mavutil
from survey_support import PARCEL_F, LocalFrame, camera_segments

from mission_io.ardupilot_rc import ArduPlaneRcMapping
from mission_io.cli import main as mission_io_main
from mission_io.flying_wing import ELEVON_FULL_SCALE_RAD, FlyingWingCommand
from mission_io.mission import Mission
from mission_io.modes import Flavour as ModeFlavour
from mission_io.modes import VehicleKind as ModeKind
from mission_io.modes import mode_table
from mission_io.terrain import open_terrain
from mission_io.waypoints import read_waypoints
from sitl.autopilot import Flavour, VehicleKind
from sitl.autopilot.offboard import rc_inputs
from sitl.autopilot.params import ParamStore, param_specs
from sitl.plants.fixed_wing import FixedWing
from sitl.process import run_with_peer

ROOT = Path(__file__).resolve().parent.parent
FloatArray = NDArray[np.float64]
SPEED_M_S = 12.0


def plan_parcel_f(tmp: Path, *args: str) -> Path:
    """`mission-io survey` of Parcel F over the parcel-f hillside (the contract's command)."""
    out = tmp / "survey.waypoints"
    assert mission_io_main(["survey", str(PARCEL_F), "--camera", "rededge", "--terrain",
                            "parcel-f", "--speed-m-s", str(SPEED_M_S), *args,
                            "--out", str(out)]) == 0
    return out


@dataclass(frozen=True)
class JobRun:
    """One `companion run` against one `sitl`: the companion's exit status and output, its
    --out directory and the SITL's own recording."""

    status: int
    stdout: str
    stderr: str
    out: Path
    record: Path
    mission: Mission


def fly_job(mission: Path, out: Path, autopilot: str, controller: str = "trmpc", *,
            seed: int = 1, sitl_args: tuple[str, ...] = (), timeout_s: float = 900.0
            ) -> JobRun:
    """`companion run --vehicle plane` listening (port 0, read back), `sitl --lockstep
    --terrain parcel-f --record` sending to it."""
    record = out.with_suffix(".sitl.tlog")
    run = run_with_peer(
        [sys.executable, "-m", "companion", "run", "--vehicle", "plane", "--connect",
         "udpin:127.0.0.1:0", "--mission", str(mission), "--terrain", "parcel-f",
         "--controller", controller, "--out", str(out), "--timeout", "120"],
        lambda port: [sys.executable, "-m", "sitl", "--vehicle", "plane", "--autopilot",
                      autopilot, "--connect", f"udpout:127.0.0.1:{port}", "--lockstep",
                      "--terrain", "parcel-f", "--seed", str(seed), "--record", str(record),
                      *sitl_args],
        timeout_s=timeout_s, listen_timeout_s=120.0, cwd=ROOT, peer_stderr=subprocess.PIPE)
    return JobRun(run.status, run.stdout.decode(), run.stderr.decode(), out, record,
                  read_waypoints(mission))


def _rc_mapping() -> ArduPlaneRcMapping:
    """The SITL ArduPlane's default RC calibration (what its overrides are decoded with)."""
    store = ParamStore(param_specs(Flavour.ARDUPILOT, VehicleKind.PLANE))
    mapping = rc_inputs(lambda name: store.get(name) if name in store else None, True).plane
    assert mapping is not None
    return mapping


@dataclass
class Recording:
    """The SITL's recording, as arrays.

    - `states`: time s, east m, north m, altitude AMSL m, height above the ground m, heading
      rad, airspeed m/s, at GLOBAL_POSITION_INT's 10 Hz (the latest VFR_HUD and ATTITUDE);
    - `companion`: per state, whether the SITL was armed in the companion's mode (OFFBOARD,
      MANUAL): the survey as the companion flew it;
    - `inputs`: time s (of the state answered), throttle, elevator rad, aileron rad of every
      actuator command the SITL received;
    - `photos`: east, north of every CAMERA_FEEDBACK.
    """

    states: FloatArray
    companion: NDArray[np.bool_]  # per state: the SITL in the companion's mode, armed
    inputs: FloatArray
    photos: FloatArray
    texts: list[str]
    frame: LocalFrame


def _is_px4(run: JobRun) -> bool:
    return "(px4," in run.stdout


def read_recording(run: JobRun) -> Recording:
    home = run.mission.items[0]
    frame = LocalFrame(home.x, home.y)
    ground = open_terrain("parcel-f")
    log = mavutil.mavlink_connection(str(run.record))
    rc = None
    states: list[tuple[float, ...]] = []
    inputs: list[tuple[float, ...]] = []
    photos: list[tuple[float, float]] = []
    texts: list[str] = []
    flavour = ModeFlavour.PX4 if run.status >= 0 and _is_px4(run) else ModeFlavour.ARDUPILOT
    companion_mode = mode_table(flavour, ModeKind.PLANE).number(
        "OFFBOARD" if flavour is ModeFlavour.PX4 else "MANUAL")
    flying = False
    flags: list[bool] = []
    airspeed = yaw = math.nan
    state_s = 0.0
    while (msg := log.recv_match()) is not None:
        kind = msg.get_type()
        if kind == "ODOMETRY":
            state_s = msg.time_usec / 1e6
        elif kind == "HEARTBEAT" and msg.get_srcSystem() == 1 and msg.get_srcComponent() == 1:
            flying = (int(msg.custom_mode) == companion_mode
                      and bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED))
        elif kind == "VFR_HUD":
            airspeed = float(msg.airspeed)
        elif kind == "ATTITUDE":
            yaw = float(msg.yaw)
        elif kind == "GLOBAL_POSITION_INT":
            lat, lon, alt = msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1e3
            x, y = frame.xy(lat, lon)
            states.append((msg.time_boot_ms / 1e3, float(x), float(y), alt,
                           alt - ground.height_m(lat, lon), yaw, airspeed))
            flags.append(flying)
        elif kind == "SET_ACTUATOR_CONTROL_TARGET":
            c = FlyingWingCommand.from_controls(list(msg.controls))
            inputs.append((msg.time_usec / 1e6, c.throttle, c.elevator_rad, c.aileron_rad))
        elif kind == "RC_CHANNELS_OVERRIDE":
            rc = rc or _rc_mapping()
            pwm = {n: int(getattr(msg, f"chan{n}_raw")) for n in range(1, 9)}
            c = rc.command({n: v for n, v in pwm.items() if 0 < v < 65535})
            inputs.append((state_s, c.throttle, c.elevator_rad, c.aileron_rad))
        elif kind == "CAMERA_FEEDBACK":
            x, y = frame.xy(msg.lat / 1e7, msg.lng / 1e7)
            photos.append((float(x), float(y)))
        elif kind == "STATUSTEXT":
            text = msg.text
            texts.append(text.decode() if isinstance(text, bytes) else str(text))
    return Recording(np.array(states).reshape(-1, 7), np.array(flags, dtype=bool),
                     np.array(inputs).reshape(-1, 4),
                     np.array(photos).reshape(-1, 2), texts, frame)


@dataclass(frozen=True)
class LaneJudged:
    """One camera stretch as the SITL flew it: how much of it the track covers (within 10 m
    of the line, flying along it; sampled at 10 Hz, so to ~1.2 m at either end), and on
    those states: the cross-track RMS, the worst height-above-ground, airspeed and heading
    errors as fractions of their references, and the worst input deviation from the SITL
    plant's trim as a fraction of full travel."""

    length_m: float
    covered_m: float
    rms_cross_track_m: float
    height_ratio: float
    airspeed_ratio: float
    mean_airspeed_ratio: float  # of the airspeed averaged over 1 s (10 samples)
    heading_ratio: float
    course_ratio: float  # the ground track's direction against the lane's
    input_ratio: tuple[float, float, float]
    photos: int
    photo_start_m: float
    photo_end_gap_m: float
    photo_spacing_m: tuple[float, float]

    def describe(self) -> str:
        return (f"{self.covered_m:.0f}/{self.length_m:.0f} m, CTE RMS "
                f"{self.rms_cross_track_m:.2f} m, h {self.height_ratio:.3f}, V "
                f"{self.airspeed_ratio:.3f} (1 s mean {self.mean_airspeed_ratio:.3f}), psi "
                f"{self.heading_ratio:.3f}, course {self.course_ratio:.3f}, inputs "
                f"{tuple(round(v, 3) for v in self.input_ratio)}, {self.photos} photos from "
                f"{self.photo_start_m:.1f} m, spacing {self.photo_spacing_m[0]:.2f}.."
                f"{self.photo_spacing_m[1]:.2f}, {self.photo_end_gap_m:.1f} m before the end")


def plant_trim() -> FloatArray:
    """(throttle, elevator, aileron) of the SITL plant's own level trim at the survey speed."""
    _, u = FixedWing().trim(SPEED_M_S)  # (aileron, elevator, throttle)
    return np.array([float(u[2]), float(u[1]), float(u[0])])


# ±20 % of full travel (docs/control.md §2): throttle 0..1, elevator and aileron ±35°
INPUT_TRAVEL = np.array([0.2, 0.2 * ELEVON_FULL_SCALE_RAD, 0.2 * ELEVON_FULL_SCALE_RAD])


def judge_lanes(run: JobRun, rec: Recording, height_m: float) -> list[LaneJudged]:
    """Each camera stretch of the mission against the SITL's recording, while the companion
    flew (not the autopilot's landing approach, which crosses some stretches)."""
    out = []
    s = rec.states
    velocity = np.gradient(s[:, 1:3], axis=0)
    trim = plant_trim()
    for segment in camera_segments(run.mission):
        a = np.array(rec.frame.xy(segment.start.x, segment.start.y), dtype=float)
        b = np.array(rec.frame.xy(segment.end.x, segment.end.y), dtype=float)
        length = float(np.linalg.norm(b - a))
        u = (b - a) / length
        normal = np.array([-u[1], u[0]])
        rel = s[:, 1:3] - a
        along, across = rel @ u, rel @ normal
        speed = np.maximum(np.linalg.norm(velocity, axis=1), 1e-9)
        on = (along >= 0) & (along <= length) & (np.abs(across) <= 10.0) & (
            (velocity @ u) / speed > math.cos(math.radians(45.0))) & rec.companion
        covered = 0.0
        if on.any():  # the span of the stretch sampled, less gaps over 3 m (10 Hz: 1.2 m)
            seen = np.sort(along[on])
            gaps = np.diff(seen)
            covered = float(seen[-1] - seen[0] - gaps[gaps > 3.0].sum())
        lane_yaw = math.atan2(u[0], u[1])  # x east, y north: clockwise from north
        heading_error = (s[on, 5] - lane_yaw + math.pi) % (2 * math.pi) - math.pi
        course = np.arctan2(velocity[on, 0], velocity[on, 1])
        course_error = (course - lane_yaw + math.pi) % (2 * math.pi) - math.pi
        t0, t1 = (float(s[on, 0].min()), float(s[on, 0].max())) if on.any() else (0.0, 0.0)
        cmds = rec.inputs[(rec.inputs[:, 0] >= t0) & (rec.inputs[:, 0] <= t1)]
        dev = np.abs(cmds[:, 1:] - trim) / INPUT_TRAVEL if len(cmds) else np.full((1, 3),
                                                                                    math.inf)
        p_rel = rec.photos - a
        p_along, p_across = p_rel @ u, p_rel @ normal
        mine = np.sort(p_along[(np.abs(p_across) < 10.0) & (p_along > -5.0)
                               & (p_along < length + 5.0)])
        spacing = np.diff(mine) if len(mine) > 1 else np.array([math.nan])
        out.append(LaneJudged(
            length, covered,
            float(np.sqrt(np.mean(across[on] ** 2))) if on.any() else math.inf,
            float(np.max(np.abs(s[on, 4] - height_m))) / height_m if on.any() else math.inf,
            float(np.max(np.abs(s[on, 6] - SPEED_M_S))) / SPEED_M_S if on.any() else math.inf,
            float(np.max(np.abs(np.convolve(s[on, 6], np.ones(10) / 10, "valid")
                                - SPEED_M_S))) / SPEED_M_S if on.sum() >= 10 else math.inf,
            float(np.max(np.abs(heading_error))) / math.pi if on.any() else math.inf,
            float(np.max(np.abs(course_error))) / math.pi if on.any() else math.inf,
            (float(dev[:, 0].max()), float(dev[:, 1].max()), float(dev[:, 2].max())),
            len(mine), float(mine[0]) if len(mine) else math.inf,
            length - float(mine[-1]) if len(mine) else math.inf,
            (float(spacing.min()), float(spacing.max()))))
    return out


def photos_off_lanes(run: JobRun, rec: Recording) -> int:
    """Photos not within 10 m of a camera stretch."""
    on = np.zeros(len(rec.photos), dtype=bool)
    for segment in camera_segments(run.mission):
        a = np.array(rec.frame.xy(segment.start.x, segment.start.y), dtype=float)
        b = np.array(rec.frame.xy(segment.end.x, segment.end.y), dtype=float)
        length = float(np.linalg.norm(b - a))
        u = (b - a) / length
        rel = rec.photos - a
        along, across = rel @ u, rel @ np.array([-u[1], u[0]])
        on |= (np.abs(across) < 10.0) & (along > -5.0) & (along < length + 5.0)
    return int((~on).sum())


def metrics(run: JobRun) -> dict[str, Any]:
    import json

    data: dict[str, Any] = json.loads((run.out / "metrics.json").read_text())
    return data
