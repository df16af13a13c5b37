"""A time-sampled reference for the quadrotor: its flat outputs (position, yaw) and their
derivatives, what the linear MPC needs to compute its reference states and inputs.

A quadrotor is differentially flat in position and yaw (Mellinger & Kumar, "Minimum snap
trajectory generation and control for quadrotors", ICRA 2011, §III): attitude, rates, thrust
and torques follow from the position's derivatives up to the snap and the yaw's up to its
second. `FlatTrajectory` holds them on a fixed step (the control loop's); `window` gives the
samples the MPC's horizon needs, the last sample held (at rest) beyond the end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.control.errors import ControlSettingsError


@dataclass(frozen=True, eq=False)
class FlatTrajectory:
    """Samples k = 0..K−1 at t = k·dt_s: NED position and its derivatives (m, m/s, m/s²,
    m/s³, m/s⁴; K × 3), yaw continuous (unwrapped, rad) and its rate and acceleration, and
    the reference height above the terrain (m; it sets the MPC's height bound)."""

    dt_s: float
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    acceleration_ned_m_s2: np.ndarray
    jerk_ned_m_s3: np.ndarray
    snap_ned_m_s4: np.ndarray
    yaw_rad: np.ndarray
    yaw_rate_rad_s: np.ndarray
    yaw_acceleration_rad_s2: np.ndarray
    height_agl_m: np.ndarray

    def __post_init__(self) -> None:
        if not (math.isfinite(self.dt_s) and self.dt_s > 0.0):
            raise ControlSettingsError(f"FlatTrajectory.dt_s: {self.dt_s!r} must be > 0")
        k = np.shape(self.position_ned_m)[0] if np.ndim(self.position_ned_m) == 2 else 0
        if k < 1:
            raise ControlSettingsError("FlatTrajectory: position_ned_m must be K × 3, K >= 1")
        for name in ("position_ned_m", "velocity_ned_m_s", "acceleration_ned_m_s2",
                     "jerk_ned_m_s3", "snap_ned_m_s4"):
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != (k, 3):
                raise ControlSettingsError(f"FlatTrajectory.{name}: shape {arr.shape}, "
                                           f"expected ({k}, 3)")
            object.__setattr__(self, name, arr)
        for name in ("yaw_rad", "yaw_rate_rad_s", "yaw_acceleration_rad_s2", "height_agl_m"):
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != (k,):
                raise ControlSettingsError(f"FlatTrajectory.{name}: shape {arr.shape}, "
                                           f"expected ({k},)")
            object.__setattr__(self, name, arr)
        for name in ("position_ned_m", "velocity_ned_m_s", "acceleration_ned_m_s2",
                     "jerk_ned_m_s3", "snap_ned_m_s4", "yaw_rad", "yaw_rate_rad_s",
                     "yaw_acceleration_rad_s2", "height_agl_m"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ControlSettingsError(f"FlatTrajectory.{name} has a non-finite value")

    @classmethod
    def from_samples(cls, dt_s: float, position_ned_m: np.ndarray, yaw_rad: np.ndarray,
                     height_agl_m: np.ndarray) -> FlatTrajectory:
        """The derivatives by central differences of the samples (one-sided at the ends,
        `numpy.gradient`): the samples should be smooth (C³ in position, C¹ in yaw) for the
        snap and the yaw acceleration to be meaningful."""
        pos = np.asarray(position_ned_m, dtype=float)
        yaw = np.unwrap(np.asarray(yaw_rad, dtype=float))
        if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] < 2:
            raise ControlSettingsError("FlatTrajectory.from_samples: position must be K × 3, "
                                       "K >= 2")
        derivs = [pos]
        for _ in range(4):
            derivs.append(np.gradient(derivs[-1], dt_s, axis=0))
        yaw_rate = np.gradient(yaw, dt_s)
        return cls(dt_s, pos, derivs[1], derivs[2], derivs[3], derivs[4], yaw, yaw_rate,
                   np.gradient(yaw_rate, dt_s), np.asarray(height_agl_m, dtype=float))

    @property
    def samples(self) -> int:
        return int(self.position_ned_m.shape[0])

    @property
    def duration_s(self) -> float:
        return (self.samples - 1) * self.dt_s

    def index(self, time_s: float) -> int:
        """The sample nearest to `time_s` (clamped to the trajectory)."""
        return min(max(round(time_s / self.dt_s), 0), self.samples - 1)

    def window(self, k: int, count: int) -> FlatTrajectory:
        """Samples k..k+count−1; beyond the end the last position and yaw are held with
        every derivative 0 (the vehicle waits there)."""
        idx = np.arange(k, k + count)
        inside = idx < self.samples
        idx = np.clip(idx, 0, self.samples - 1)
        held = inside[:, None].astype(float)

        def take(arr: np.ndarray, derivative: bool) -> np.ndarray:
            out = arr[idx]
            if derivative and not np.all(inside):
                out = out * (held if out.ndim == 2 else inside)
            return out

        return FlatTrajectory(self.dt_s, take(self.position_ned_m, False),
                              take(self.velocity_ned_m_s, True),
                              take(self.acceleration_ned_m_s2, True),
                              take(self.jerk_ned_m_s3, True), take(self.snap_ned_m_s4, True),
                              take(self.yaw_rad, False), take(self.yaw_rate_rad_s, True),
                              take(self.yaw_acceleration_rad_s2, True),
                              take(self.height_agl_m, False))
