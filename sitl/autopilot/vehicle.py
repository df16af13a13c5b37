"""One simulated vehicle: plant + onboard controller + local frame + terrain + wind + battery +
ground contact.

`SimVehicle.step(t, target)` runs the onboard controller and the plant for one plant step and
then settles the ground: an aircraft whose lowest point reaches the terrain is either resting
(clamped onto the surface, levelled, velocity into the ground removed) or crashed (impact or
sliding speed above `GroundContactParams`' limits: frozen where it hit, reported once through
`events`); the rover follows the terrain (its plant is planar over the terrain's gradient, its
height and tilt come from the DEM). `state()` gives the navigation view (NED, geodetic,
attitude) that telemetry and the mode logic read; it is computed lazily, once per step at most.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pyproj import CRS, Transformer

from mission_io.flying_wing import FlyingWingCommand
from mission_io.quadrotor import outputs_from_motor_thrusts
from mission_io.rover4ws import Rover4wsCommand
from sitl.autopilot.modes import VehicleKind
from sitl.environment import (
    ContactState,
    GroundContact,
    GroundContactParams,
    LocalFrame,
    LocalTerrain,
    QuadraticTerrain,
    Terrain,
    Wind,
    rover_ground_pose,
)
from sitl.errors import SettingsError, TerrainError
from sitl.onboard.targets import ActuatorTarget, NavTarget, OnboardController
from sitl.plants.fixed_wing import FixedWing, FixedWingParams
from sitl.plants.quadrotor import Quadrotor, QuadrotorParams
from sitl.plants.rigid_body import (
    euler_to_quaternion,
    make_rigid_body_state,
    quaternion_to_euler,
    rotation_body_to_ned,
)
from sitl.plants.rover4ws import Rover4ws, Rover4wsParams
from sitl.plants.variation import PlantScales, scaled_params

STANDARD_GRAVITY_M_S2 = 9.80665
Vector3 = tuple[float, float, float]


def flat_terrain(lat_deg: float, lon_deg: float, alt_amsl_m: float,
                 half_size_m: float = 200_000.0) -> Terrain:
    """Level ground at `alt_amsl_m` for `half_size_m` around a point (when no DEM is given)."""
    crs = CRS.from_proj4(f"+proj=aeqd +lat_0={lat_deg!r} +lon_0={lon_deg!r} +ellps=WGS84 "
                         "+units=m +no_defs")
    h = half_size_m
    return QuadraticTerrain(crs, (-h, -h, h, h), h0_m=alt_amsl_m)


def terrain_at_home(terrain: Terrain, lat_deg: float, lon_deg: float) -> LocalTerrain:
    """`terrain` in the local frame at home; a home the terrain has no height for is a
    `TerrainError` that says where home is and what the terrain covers, in degrees, and the
    terrain's CRS (the terrain's own error speaks in its native coordinates)."""
    try:
        return terrain.local(lat_deg, lon_deg)
    except TerrainError as exc:
        source = getattr(terrain, "source", "the terrain")
        raise TerrainError(
            f"home {lat_deg:.6f}, {lon_deg:.6f} has no height in {source}: "
            f"{terrain_coverage(terrain)}") from exc


def terrain_coverage(terrain: Terrain) -> str:
    """"it covers lat A..B, lon C..D (CRS ...)": a terrain's footprint in degrees."""
    to_geo = Transformer.from_crs(terrain.crs, "EPSG:4326", always_xy=True)
    lon0, lat0, lon1, lat1 = to_geo.transform_bounds(*terrain.bounds_xy)
    return (f"it covers lat {lat0:.6f}..{lat1:.6f}, lon {lon0:.6f}..{lon1:.6f} "
            f"(CRS {crs_text(terrain.crs)})")


def crs_text(crs: CRS) -> str:
    """A CRS as a person reads it: its name and EPSG code, or its PROJ string when it has
    neither (a custom projection is named "unknown")."""
    name = crs.name if crs.name and crs.name.lower() != "unknown" else ""
    epsg = crs.to_epsg()
    if epsg is not None:
        return f"{name}, EPSG:{epsg}" if name else f"EPSG:{epsg}"
    if name:
        return name
    with warnings.catch_warnings():  # "you will likely lose information": fine for a message
        warnings.simplefilter("ignore")
        return str(crs.to_proj4())


@dataclass(frozen=True, slots=True)
class BatteryParams:
    """A lithium pack: `cells` in series, `capacity_ah`; open-circuit voltage linear in the
    state of charge between `empty_cell_v` and `full_cell_v`, and an internal resistance."""

    cells: int = 6
    capacity_ah: float = 5.0
    full_cell_v: float = 4.2
    empty_cell_v: float = 3.3
    internal_resistance_ohm: float = 0.02

    def __post_init__(self) -> None:
        if self.cells < 1 or not self.capacity_ah > 0 or not self.full_cell_v > self.empty_cell_v:
            raise SettingsError(f"bad battery {self}")


@dataclass(slots=True)
class Battery:
    params: BatteryParams
    consumed_ah: float = 0.0
    current_a: float = 0.0
    energy_j: float = 0.0

    @property
    def remaining(self) -> float:
        """State of charge, 0..1."""
        return max(0.0, 1.0 - self.consumed_ah / self.params.capacity_ah)

    @property
    def voltage_v(self) -> float:
        p = self.params
        ocv = p.cells * (p.empty_cell_v + (p.full_cell_v - p.empty_cell_v) * self.remaining)
        return max(0.0, ocv - self.current_a * p.internal_resistance_ohm)

    def draw(self, current_a: float, dt_s: float) -> None:
        self.current_a = current_a
        self.consumed_ah += current_a * dt_s / 3600.0
        self.energy_j += current_a * self.voltage_v * dt_s


@dataclass(frozen=True, slots=True)
class VehicleState:
    """The navigation view of the vehicle at `time_s` (what an EKF would report)."""

    time_s: float
    position_ned_m: Vector3
    velocity_ned_m_s: Vector3
    quaternion: tuple[float, float, float, float]  # w, x, y, z; body -> NED
    euler_rad: Vector3  # roll, pitch, yaw
    rates_rad_s: Vector3  # body p, q, r
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    ground_amsl_m: float
    airspeed_m_s: float
    throttle: float  # 0..1
    on_ground: bool
    crashed: bool
    #: False off the terrain (outside the DEM): `ground_amsl_m` is then the last ground known,
    #: which the vehicle keeps flying and landing on
    terrain_known: bool = True

    @property
    def height_agl_m(self) -> float:
        return self.alt_amsl_m - self.ground_amsl_m

    @property
    def groundspeed_m_s(self) -> float:
        return math.hypot(self.velocity_ned_m_s[0], self.velocity_ned_m_s[1])

    @property
    def yaw_rad(self) -> float:
        return self.euler_rad[2]


ControllerFactory = Callable[[VehicleKind, Any], OnboardController]


def _mean_clipped(values: list[float]) -> float:
    return sum(min(max(v, 0.0), 1.0) for v in values) / len(values)


def default_controller(kind: VehicleKind, plant_params: Any) -> OnboardController:
    """The SITL's onboard controllers (sitl.onboard.plane / copter / rover)."""
    if kind is VehicleKind.PLANE:
        from sitl.onboard.plane import PlaneController
        return PlaneController(plant_params)
    if kind is VehicleKind.COPTER:
        from sitl.onboard.copter import CopterController
        return CopterController(plant_params)
    from sitl.onboard.rover import RoverController
    return RoverController(plant_params)


@dataclass(frozen=True, slots=True)
class VehicleSetup:
    kind: VehicleKind
    yaw0_rad: float = 0.0
    battery: BatteryParams = field(default_factory=BatteryParams)


class SimVehicle:
    """The plant and its world. Positions are NED metres about the frame's origin (home)."""

    def __init__(self, setup: VehicleSetup, terrain: LocalTerrain, wind: Wind | None = None,
                 controller: OnboardController | None = None,
                 controller_factory: ControllerFactory | None = None) -> None:
        self.kind = setup.kind
        self.terrain = terrain
        self.frame: LocalFrame = terrain.frame
        self.wind = wind
        self.battery = Battery(setup.battery)
        self.crashed = False
        self.crash_message = ""
        self.on_ground = True
        self.odometer_m = [0.0, 0.0, 0.0, 0.0]  # wheel distances fl, fr, rl, rr (rover)
        self.last_u: np.ndarray
        self._wind_ned: np.ndarray | None = None
        self._state: VehicleState | None = None
        self._last_ground_down = terrain.frame.origin_alt_m - self._ground_amsl(0.0, 0.0)
        self.plant: Any
        #: the vehicle as designed: what its onboard controller is built for
        self.nominal_params: Any
        if self.kind is VehicleKind.PLANE:
            self.nominal_params = FixedWingParams()
            self.contact = GroundContact(terrain, GroundContactParams.fixed_wing())
        elif self.kind is VehicleKind.COPTER:
            self.nominal_params = QuadrotorParams()
            self.contact = GroundContact(terrain, GroundContactParams.multirotor())
        else:
            self.nominal_params = Rover4wsParams()
            self.contact = GroundContact(terrain)
        self.scales = PlantScales()
        self.plant = self._make_plant(self.nominal_params)
        self.dt_s: float = self.plant.params.dt_s
        if controller is None:
            factory = controller_factory if controller_factory is not None else (
                globals()["default_controller"])  # looked up now: tests may substitute it
            controller = factory(self.kind, self.nominal_params)
        self.controller = controller
        self.x = self.resting_state(0.0, 0.0, setup.yaw0_rad)
        self.last_u = self._idle_input()

    # -- the plant -----------------------------------------------------------------------------

    def _make_plant(self, params: Any) -> Any:
        if self.kind is VehicleKind.PLANE:
            return FixedWing(params)
        if self.kind is VehicleKind.COPTER:
            return Quadrotor(params)
        return Rover4ws(params, terrain_gradient=self._gradient)

    def set_scales(self, scales: PlantScales) -> None:
        """Fly a varied plant from the next step on (`sitl.plants.variation`: mass and
        aerodynamics scaled); the state carries over, the onboard controller keeps the nominal
        model. SettingsError if the varied parameters are not a valid plant."""
        if scales == self.scales:
            return
        self.plant = self._make_plant(scaled_params(self.nominal_params, scales))
        self.scales = scales

    # -- terrain -------------------------------------------------------------------------------

    def _ground_amsl(self, north_m: float, east_m: float) -> float:
        return self._ground_known(north_m, east_m)[0]

    def _ground_known(self, north_m: float, east_m: float) -> tuple[float, bool]:
        """Ground height (m AMSL) under a point, and whether the terrain covers it; off the
        map, the last ground we knew."""
        try:
            return self.terrain.height_m(north_m, east_m), True
        except TerrainError:  # off the map: keep the last ground we knew
            return self.frame.origin_alt_m - self._last_ground_down, False

    def ground_down_m(self, north_m: float, east_m: float) -> float:
        """NED down of the ground under a point (the last known ground off the map)."""
        down = self.frame.origin_alt_m - self._ground_amsl(north_m, east_m)
        self._last_ground_down = down
        return down

    def _gradient(self, north_m: float, east_m: float) -> tuple[float, float]:
        try:
            return self.terrain.gradient(north_m, east_m)
        except TerrainError:
            return 0.0, 0.0

    # -- states --------------------------------------------------------------------------------

    def resting_state(self, north_m: float, east_m: float, yaw_rad: float) -> np.ndarray:
        """At rest on the ground at a point, level, motors stopped."""
        if self.kind is VehicleKind.ROVER4WS:
            return np.asarray(self.plant.initial_state(north_m, east_m, yaw_rad), dtype=float)
        down = self.ground_down_m(north_m, east_m)
        x = make_rigid_body_state((north_m, east_m, down), euler_rad=(0.0, 0.0, yaw_rad))
        extra = 2 if self.kind is VehicleKind.PLANE else 4
        return np.array(x + [0.0] * extra)

    def _idle_input(self) -> np.ndarray:
        return np.zeros({VehicleKind.PLANE: 3, VehicleKind.COPTER: 4,
                         VehicleKind.ROVER4WS: 6}[self.kind])

    def hand_launch(self, airspeed_m_s: float, heading_rad: float | None = None,
                    flight_path_rad: float = 0.0, height_m: float = 2.0) -> None:
        """Throw the plane: `height_m` above the ground, at `airspeed_m_s` along `heading_rad`
        (None: the way it stands) climbing at `flight_path_rad`, in the trim of that flight
        (PlaneController.launch_state when the controller offers it, else the plant's own)."""
        if self.kind is not VehicleKind.PLANE:
            return
        n, e = float(self.x[0]), float(self.x[1])
        if heading_rad is None:
            _, _, heading_rad = quaternion_to_euler(*(float(v) for v in self.x[6:10]))
        down = self.ground_down_m(n, e) - height_m
        launch = getattr(self.controller, "launch_state", None)
        x: np.ndarray | None = None
        if launch is not None:
            try:
                x = np.asarray(launch((n, e, down), heading_rad, airspeed_m_s,
                                      flight_path_rad=flight_path_rad), dtype=float)
            except TypeError:
                x = None
        if x is None or x.shape != self.x.shape:
            x, _ = self.plant.trim(airspeed_m_s, flight_path_rad, position_ned_m=(n, e, down),
                                   heading_rad=heading_rad)
        self.x = np.asarray(x, dtype=float)
        self.on_ground = False
        self.controller.reset()
        self._state = None

    # -- the step ------------------------------------------------------------------------------

    def step(self, t: float, target: NavTarget, armed: bool) -> list[str]:
        """One plant step from time t. Returns events: "crash: <text>", "touchdown", "liftoff"."""
        self._state = None
        if self.crashed:
            return []
        kind = self.kind
        if kind is not VehicleKind.ROVER4WS and self.wind is not None:
            n, e, d = float(self.x[0]), float(self.x[1]), float(self.x[2])
            speed = math.sqrt(float(self.x[3]) ** 2 + float(self.x[4]) ** 2
                              + float(self.x[5]) ** 2)
            agl = self._last_ground_down - d
            self._wind_ned = np.array(self.wind.sample(t, self.dt_s, (n, e, d), speed,
                                                       max(agl, 0.0)))
        try:
            if not armed:
                u = self._idle_input()  # motors stopped (the autopilot resets the controller
                # when it arms)
            elif kind is VehicleKind.ROVER4WS and isinstance(target, ActuatorTarget):
                # the 4WS interface, decoded by its one shared definition (mission_io.rover4ws)
                c = Rover4wsCommand.from_controls(target.controls)
                u = np.array((c.delta_front_rad, c.delta_rear_rad, c.omega_fl_rad_s,
                              c.omega_fr_rad_s, c.omega_rl_rad_s, c.omega_rr_rad_s))
            else:
                u = np.asarray(self.controller.update(t, self.x, target, self._wind_ned),
                               dtype=float)
            self.last_u = u
            x_next = self.plant.step(t, self.x, u, self._wind_ned)
        except (ArithmeticError, ValueError) as exc:
            # a diverged simulation is reported like a crash, never a dead endpoint
            self.crashed = True
            self.crash_message = f"CRASH: simulation diverged ({exc})"[:50]
            return [f"crash: {self.crash_message}"]
        self._draw_battery(u, armed)
        if kind is VehicleKind.ROVER4WS:
            self._odometry(x_next)
            self.x = x_next
            return []
        return self._settle(x_next)

    def _draw_battery(self, u: np.ndarray, armed: bool) -> None:
        if not armed:
            self.battery.draw(0.2, self.dt_s)  # avionics only
            return
        # plain floats: numpy's reductions cost microseconds on four numbers
        if self.kind is VehicleKind.COPTER:
            level = _mean_clipped(u.tolist())
            current = 0.5 + 60.0 * level**1.5
        elif self.kind is VehicleKind.PLANE:
            current = 0.3 + 20.0 * min(max(float(u[2]), 0.0), 1.0) ** 1.5
        else:
            w = u.tolist()
            current = 1.0 + 10.0 * (abs(w[2]) + abs(w[3]) + abs(w[4]) + abs(w[5])) / 32.0
        self.battery.draw(current, self.dt_s)

    def _odometry(self, x_next: np.ndarray) -> None:
        radius = self.plant.params.wheel_radius_m
        for i in range(4):
            self.odometer_m[i] += float(x_next[8 + i]) * radius * self.dt_s

    def _settle(self, x: np.ndarray) -> list[str]:
        """Ground contact for an aircraft after a plant step."""
        n, e, d = float(x[0]), float(x[1]), float(x[2])
        ground = self.ground_down_m(n, e)
        was_on_ground = self.on_ground
        if d < ground - self.contact.params.touch_tolerance_m:
            self.x = x
            self.on_ground = False
            return ["liftoff"] if was_on_ground else []
        qw, qx, qy, qz = (float(v) for v in x[6:10])
        r = rotation_body_to_ned(qw, qx, qy, qz)
        u, v, w = float(x[3]), float(x[4]), float(x[5])
        vn = r[0] * u + r[1] * v + r[2] * w
        ve = r[3] * u + r[4] * v + r[5] * w
        vd = r[6] * u + r[7] * v + r[8] * w
        report = self.contact.check((n, e, d), (vn, ve, vd))
        if report.state is ContactState.CRASHED and not was_on_ground:
            self.crashed = True
            self.crash_message = report.message
            x[3:6] = 0.0
            x[10:13] = 0.0
            x[2] = min(d, ground)
            self.x = x
            self.on_ground = True
            return [f"crash: {report.message}"]
        # Resting or sliding on the surface: clamp onto it, level, keep the heading; a plane
        # slides to a stop (friction 0.5 g), a copter's skids hold it.
        _, _, yaw = quaternion_to_euler(qw, qx, qy, qz)
        if self.kind is VehicleKind.PLANE:
            speed = math.hypot(vn, ve)
            slowed = max(0.0, speed - 0.5 * STANDARD_GRAVITY_M_S2 * self.dt_s)
            scale = slowed / speed if speed > 1e-9 else 0.0
            vn, ve = vn * scale, ve * scale
        else:
            vn = ve = 0.0
        vd = min(vd, 0.0)  # only the motion into the ground is stopped: lift-off stays possible
        quat = euler_to_quaternion(0.0, 0.0, yaw)
        cy, sy = math.cos(yaw), math.sin(yaw)
        x[0:3] = (n, e, min(d, ground))
        x[3:6] = (cy * vn + sy * ve, -sy * vn + cy * ve, vd)
        x[6:10] = quat
        x[10:13] = 0.0
        self.x = x
        self.on_ground = True
        return [] if was_on_ground else ["touchdown"]

    # -- views ---------------------------------------------------------------------------------

    def state(self, t: float) -> VehicleState:
        cached = self._state
        if cached is not None and cached.time_s == t:
            return cached
        x = self.x
        if self.kind is VehicleKind.ROVER4WS:
            n, e, yaw = float(x[0]), float(x[1]), float(x[2])
            vx, vy, r = float(x[3]), float(x[4]), float(x[5])
            try:
                pose = rover_ground_pose(self.terrain, n, e, yaw)
                down, roll, pitch = pose.down_m, pose.roll_rad, pose.pitch_rad
            except TerrainError:
                down, roll, pitch = self._last_ground_down, 0.0, 0.0
            cy, sy = math.cos(yaw), math.sin(yaw)
            vel = (cy * vx - sy * vy, sy * vx + cy * vy, 0.0)
            qr = euler_to_quaternion(roll, pitch, yaw)
            quat = (qr[0], qr[1], qr[2], qr[3])
            euler = (roll, pitch, yaw)
            rates = (0.0, 0.0, r)
            airspeed = math.hypot(vx, vy)
            throttle = (abs(float(x[8])) + abs(float(x[9])) + abs(float(x[10]))
                        + abs(float(x[11]))) / (4.0 * self.plant.params.max_wheel_speed_rad_s)
            pos = (n, e, down)
            on_ground = True
        else:
            n, e, down = float(x[0]), float(x[1]), float(x[2])
            qw, qx, qy, qz = (float(v) for v in x[6:10])
            rm = rotation_body_to_ned(qw, qx, qy, qz)
            u, v, w = float(x[3]), float(x[4]), float(x[5])
            vel = (rm[0] * u + rm[1] * v + rm[2] * w, rm[3] * u + rm[4] * v + rm[5] * w,
                   rm[6] * u + rm[7] * v + rm[8] * w)
            quat = (qw, qx, qy, qz)
            euler = quaternion_to_euler(qw, qx, qy, qz)
            rates = (float(x[10]), float(x[11]), float(x[12]))
            wind = self._wind_ned
            if wind is None:
                airspeed = math.sqrt(u * u + v * v + w * w)
            else:
                airspeed = math.sqrt((vel[0] - wind[0]) ** 2 + (vel[1] - wind[1]) ** 2
                                     + (vel[2] - wind[2]) ** 2)
            lu = self.last_u
            throttle = (min(max(float(lu[2]), 0.0), 1.0) if self.kind is VehicleKind.PLANE
                        else _mean_clipped(lu.tolist()))
            pos = (n, e, down)
            on_ground = self.on_ground
        lat, lon = self.frame.to_geodetic(pos[0], pos[1])
        ground_amsl, terrain_known = self._ground_known(pos[0], pos[1])
        state = VehicleState(
            time_s=t, position_ned_m=pos, velocity_ned_m_s=vel, quaternion=quat,
            euler_rad=euler, rates_rad_s=rates, lat_deg=lat, lon_deg=lon,
            alt_amsl_m=self.frame.origin_alt_m - pos[2], ground_amsl_m=ground_amsl,
            airspeed_m_s=airspeed, throttle=throttle, on_ground=on_ground,
            crashed=self.crashed, terrain_known=terrain_known)
        self._state = state
        return state

    def actuator_outputs(self) -> list[float]:
        """The measured actuator state, normalised like SET_ACTUATOR_CONTROL_TARGET group 0
        (rover: `mission_io.rover4ws` order and scaling; plane: `mission_io.flying_wing`'s
        aileron, elevator (+ nose up), rudder, throttle from the elevon positions; copter:
        `mission_io.quadrotor`'s four motor thrusts / max)."""
        x = self.x
        if self.kind is VehicleKind.ROVER4WS:
            return Rover4wsCommand(float(x[6]), float(x[7]), float(x[8]), float(x[9]),
                                   float(x[10]), float(x[11])).to_controls()
        if self.kind is VehicleKind.PLANE:  # mission_io.flying_wing's scaling and signs
            return FlyingWingCommand.from_elevons(float(x[13]), float(x[14]),
                                                  float(self.last_u[2])).to_controls()
        return outputs_from_motor_thrusts(x[13:17].tolist())  # mission_io.quadrotor's
