"""The rover run's telemetry.csv: one row per control step (every ODOMETRY answered while the
job commanded), in the map's CRS and in the autopilot's local frame.

Columns: ``time_s`` (vehicle time), ``lat_deg``, ``lon_deg``, ``x_m``, ``y_m`` (the map's CRS),
``theta_map_rad`` (counter-clockwise from grid east), then `rover_link.STEP_COLUMNS` without
its time: the local frame's ``east_m``, ``north_m``, ``theta_rad``; the signed speed and yaw rate;
the axle angles measured (ACTUATOR_OUTPUT_STATUS carried to the state's time) and commanded
(rad, positive left), the wheel speeds commanded and measured (rad/s, fl fr rl rr), the wheel
distances (WHEEL_DISTANCE), the controller's projection (arc length, piece, lateral and heading
errors), the CoG speed asked, the QP's slip spread and fallback, the steering limits' flags,
and the step's CPU and wall time (µs).
"""

from __future__ import annotations

import csv
import io

import numpy as np

from companion.jobs.rover import RoverReport
from companion.jobs.rover_link import STEP_COLUMNS
from companion.jobs.rover_metrics import MapTrack

CSV_COLUMNS = ("time_s", "lat_deg", "lon_deg", "x_m", "y_m", "theta_map_rad",
               *STEP_COLUMNS[1:])


def telemetry_csv(report: RoverReport, track: MapTrack) -> str:
    """telemetry.csv's text (module docstring)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    log = report.log
    if len(log):
        head = np.column_stack([log[:, 0], track.lat_deg, track.lon_deg, track.x_m, track.y_m,
                                track.theta_rad])
        for a, b in zip(head.tolist(), log[:, 1:].tolist(), strict=True):
            w.writerow([f"{a[0]:.3f}", f"{a[1]:.9f}", f"{a[2]:.9f}", f"{a[3]:.4f}",
                        f"{a[4]:.4f}", f"{a[5]:.5f}", *(f"{v:.6g}" for v in b)])
    return buf.getvalue()


__all__ = ["CSV_COLUMNS", "telemetry_csv"]
