"""The 4WS rover's wheel-speed QP (Mammarella et al., Biosystems Eng. 223 (2022), §4.1.1,
Eq. 27-33), posed so that it is well defined in every steering configuration.

What the paper asks: four wheel speeds v = (v_Fl, v_Fr, v_Rl, v_Rr) minimising ||alpha v - beta||^2
(Eq. 30) — the desired speed when the axles are parallel (Eq. 31: alpha = (1, 1, 1, 1),
beta = 4 v_des), the desired yaw rate about the ICR otherwise (Eq. 32, garbled in the text; its
intent: sum_ij v_ij / r_ij = 4 Omega_des) — subject to the no-slip constraints |A v| <= eps of
Eq. 33 (Eq. 27's second row has cos for sin; Eq. 33 has it right), eps in [1e-3, 1e-2].

Derived from the geometry instead (`companion.control.rover_geometry`): with the wheels at
their Ackermann headings for the *measured* axle angles, the slip-free speeds are
v_ij = V rho_ij for one CoG speed V (every wheel's Omega_ij = v_ij / r_ij equal, Eq. 28-29,
written per unit CoG speed so that r -> infinity stays finite). The decision variables are the
CoG speeds each wheel implies, z_ij = v_ij / rho_ij (= Omega_ij r_CoG). In them the rows of
Eq. 33 are pair differences times geometric factors: v_Fl cos d_Fl - v_Rl cos d_Rl =
(vx - kappa y_l) (z_Fl - z_Rl) and v_Fl sin d_Fl - v_Fr sin d_Fr = (vy + kappa a) (z_Fl - z_Fr),
and so on — factors that vanish when an axle points straight ahead, where Eq. 33 would let the
left and right wheels differ (skid steering, with lateral slip). Dropping the factors and adding
the two diagonals gives the constraints used:

    |z_ij - z_kl| <= eps * v_scale      for all six pairs of wheels

with eps read as a slip *ratio* (the simulator's slip is one), v_scale the common speed aimed
at (below). The wheel limits |rho_ij z_ij| <= 8 rad/s x wheel radius are bounds on each z_ij.
The cost: (z_ij - V_des)^2 + l^2 (kappa z_ij - Omega_des)^2 summed over the wheels, i.e. the
desired CoG speed and the desired yaw rate (kappa z is the yaw rate a wheel implies; l weights
it as the speed of a point l from the CoG, default 1 m ~ the wheels' 0.9 m). That is
(1 + l^2 kappa^2) (z_ij - z*)^2 + const with z* = (V_des + l^2 kappa Omega_des) / (1 + l^2 kappa^2):
the paper's two cases in one, continuous — parallel axles (kappa = 0) give z* = V_des
(Eq. 31) exactly, the yaw rate's weight grows with kappa (Eq. 32's intent) — so H = I and
f = -z*. H and A never change: each step changes f and the row bounds only, which is what the
QP interface (`companion.control.qp`) sets up once and warm-starts.

Consistent inputs (z* within the limits) give z_ij = z* exactly: the analytic ICR speeds.
Beyond a wheel's limit the fastest wheel saturates and the others stay within eps of it: the
rover slows down instead of slipping.

Degenerate cases, each explicit: standstill (V_des = Omega_des = 0: all wheels 0, no solve);
parallel axles, straight or crab (ICR at infinity: z* = V_des, every rho = 1); a wheel at the
ICR (rho = 0: its speed is 0 whatever z, its bound is dropped); the ICR between the wheels
(rho < 0 on the inner side: those wheels roll backwards, which the signs of rho carry through).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from companion.control.errors import ControlSettingsError
from companion.control.qp import SOLVERS, QpSolver, QpStatus, make_solver
from companion.control.rover_geometry import AxleMotion, Quad, RoverGeometry, axle_motion

#: the six wheel pairs (fl, fr, rl, rr = 0..3): Eq. 33's four (sides, axles) + the diagonals
PAIRS = ((0, 2), (1, 3), (0, 1), (2, 3), (0, 3), (1, 2))
_NO_BOUND = math.inf
#: a wheel closer than this (rim speed per unit CoG speed) to the ICR turns on the spot
_AT_ICR = 1e-9
#: below this curvature (1/m, a 10 km radius) the status calls the axles parallel
_PARALLEL_CURVATURE = 1e-4


class WheelMode(enum.Enum):
    STANDSTILL = "standstill"  # nothing asked: every wheel 0, no solve
    PARALLEL = "parallel"  # ICR at infinity: straight ahead or a crab; the speed is tracked
    ICR = "icr"  # a turn about an ICR outside the track
    ICR_INSIDE_TRACK = "icr_inside_track"  # a wheel at or inside the ICR (rolls backwards)


@dataclass(frozen=True)
class WheelQpSettings:
    """eps (`slip_tolerance`, a slip ratio, the paper's [1e-3, 1e-2]); the least common speed
    eps scales with (`speed_floor_m_s`: at walking pace and below, the tolerance is
    eps x 5 cm/s); l (`yaw_rate_weight_m`, module docstring); the QP solver."""

    slip_tolerance: float = 5e-3
    speed_floor_m_s: float = 0.05
    yaw_rate_weight_m: float = 1.0
    solver: str = "daqp"
    warm_start: bool = True

    def __post_init__(self) -> None:
        if not (1e-3 <= self.slip_tolerance <= 1e-2):
            raise ControlSettingsError("WheelQpSettings.slip_tolerance must be in [1e-3, 1e-2] "
                                       f"(the paper's range), got {self.slip_tolerance!r}")
        for name in ("speed_floor_m_s", "yaw_rate_weight_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ControlSettingsError(f"WheelQpSettings.{name} must be finite and >= 0, "
                                           f"got {value!r}")
        if self.speed_floor_m_s <= 0.0:
            raise ControlSettingsError("WheelQpSettings.speed_floor_m_s must be > 0")
        if self.solver not in SOLVERS:
            raise ControlSettingsError(f"WheelQpSettings.solver must be one of "
                                       f"{', '.join(SOLVERS)}, got {self.solver!r}")


class WheelSpeeds(NamedTuple):
    """One solve: rim speeds (m/s) and wheel speeds (rad/s) in the order fl, fr, rl, rr."""

    rim_speeds_m_s: Quad
    wheel_speeds_rad_s: Quad
    mode: WheelMode
    qp_status: QpStatus | None  # None: no solve (standstill)
    iterations: int
    fallback: bool  # the QP failed: every wheel at the common speed clip(z*), exact no-slip
    target_speed_m_s: float  # z*, the CoG speed aimed at
    speed_m_s: float  # the CoG speed the wheels give (their least-squares motion)
    limited: bool  # a wheel limit held the speed below z*
    spread: float  # max |z_ij - z_kl| / v_scale: the solution's slip measure (<= eps)
    curvature_1_m: float  # kappa of the axle angles solved for


class WheelSpeedQp:
    """The wheel-speed QP, set up once (H, A constant), warm-started every step."""

    def __init__(self, geometry: RoverGeometry | None = None,
                 settings: WheelQpSettings | None = None, solver: QpSolver | None = None
                 ) -> None:
        """`solver`: a QP solver to use instead of `settings.solver` (tests, benchmarks)."""
        self.geometry = geometry if geometry is not None else RoverGeometry()
        self.settings = settings if settings is not None else WheelQpSettings()
        pairs = np.zeros((len(PAIRS), 4))
        for row, (i, j) in enumerate(PAIRS):
            pairs[row, i], pairs[row, j] = 1.0, -1.0
        self._a = np.vstack([pairs, np.eye(4)])
        self._solver = solver if solver is not None else make_solver(
            self.settings.solver, warm_start=self.settings.warm_start)
        big = 1e3 * self.geometry.max_rim_speed_m_s  # far outside any feasible z
        self._solver.setup(np.eye(4), self._a, np.full(4, -big), np.full(4, big),
                           np.full(self._a.shape[0], -_NO_BOUND),
                           np.full(self._a.shape[0], _NO_BOUND))
        self._vmax = self.geometry.max_rim_speed_m_s
        self._inv_r = 1.0 / self.geometry.wheel_radius_m
        self._lower = np.empty(self._a.shape[0])
        self._upper = np.empty(self._a.shape[0])
        self._f = np.empty(4)

    @property
    def solver_name(self) -> str:
        return self._solver.name

    def forget(self) -> None:
        """Drop the warm start."""
        self._solver.forget()

    def target_speed_m_s(self, motion: AxleMotion, speed_m_s: float,
                         yaw_rate_rad_s: float) -> float:
        """z*: the CoG speed that best gives the desired speed and yaw rate (module doc)."""
        lk = self.settings.yaw_rate_weight_m * motion.curvature_1_m
        return ((speed_m_s + self.settings.yaw_rate_weight_m * lk * yaw_rate_rad_s)
                / (1.0 + lk * lk))

    def solve(self, delta_front_rad: float, delta_rear_rad: float, speed_m_s: float,
              yaw_rate_rad_s: float) -> WheelSpeeds:
        """Wheel speeds for the axle angles as they are (measured; + left) that give the
        desired signed CoG speed and yaw rate (+ counter-clockwise) without slip."""
        motion = axle_motion(delta_front_rad, delta_rear_rad, self.geometry)
        rho = motion.rim_factors
        if speed_m_s == 0.0 and yaw_rate_rad_s == 0.0:
            zero = (0.0, 0.0, 0.0, 0.0)
            return WheelSpeeds(zero, zero, WheelMode.STANDSTILL, None, 0, False, 0.0, 0.0,
                               False, 0.0, motion.curvature_1_m)
        mode = (WheelMode.ICR_INSIDE_TRACK if min(rho) <= _AT_ICR
                else WheelMode.PARALLEL if abs(motion.curvature_1_m) < _PARALLEL_CURVATURE
                else WheelMode.ICR)
        target = self.target_speed_m_s(motion, speed_m_s, yaw_rate_rad_s)
        vmax = self._vmax
        limits = [vmax / abs(r) if abs(r) > _AT_ICR else _NO_BOUND for r in rho]
        common = min(limits)  # the fastest common CoG speed every wheel allows
        scale = max(min(abs(target), common), self.settings.speed_floor_m_s)
        tol = self.settings.slip_tolerance * scale
        self._lower[:] = [-tol] * len(PAIRS) + [-lim for lim in limits]
        self._upper[:] = [tol] * len(PAIRS) + limits
        self._f.fill(-target)
        res = self._solver.solve(self._f, self._lower, self._upper)
        if res.status is QpStatus.SOLVED and res.y is not None:
            z = res.y.tolist()
            fallback = False
        else:  # always feasible and slip-free: every wheel at the common speed
            zc = max(-common, min(common, target))
            z = [zc, zc, zc, zc]
            fallback = True
        rims = [max(-vmax, min(vmax, r * zi)) for r, zi in zip(rho, z, strict=True)]
        inv_r = self._inv_r
        # the wheels' least-squares motion along the no-slip one: sum rho^2 z / sum rho^2
        achieved = (sum(r * r * zi for r, zi in zip(rho, z, strict=True))
                    / sum(r * r for r in rho))
        # max |z_ij - z_kl| over every pair = max - min (a wheel at the ICR excluded)
        moving = [zi for r, zi in zip(rho, z, strict=True) if abs(r) > _AT_ICR]
        spread = (max(moving) - min(moving)) / scale
        return WheelSpeeds(
            (rims[0], rims[1], rims[2], rims[3]),
            (rims[0] * inv_r, rims[1] * inv_r, rims[2] * inv_r, rims[3] * inv_r),
            mode, res.status, res.iterations, fallback, target, achieved,
            abs(achieved) < abs(target) * (1.0 - self.settings.slip_tolerance), spread,
            motion.curvature_1_m)
