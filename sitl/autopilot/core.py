"""The simulated autopilot, sans-I/O: feed it MAVLink messages, step it, send what it returns.

`Autopilot.on_message(msg, wall_s)` handles one received message and returns the replies;
`Autopilot.step()` advances the simulation by one plant step and returns the telemetry that
became due and anything the step caused (mode changes, STATUSTEXT, MISSION_ITEM_REACHED). The
asyncio endpoint (`sitl.autopilot.endpoint`) only moves bytes and paces the loop; every rule
of the vehicle lives here, so unit tests drive it with parsed pymavlink messages.

Time: simulated time is the clock's (`clock.time_usec`, `time_boot_ms`), advanced only by
`step`; every timer of the vehicle (failsafes, setpoint streams, mission hold times) runs on it,
so a lockstep run is deterministic. Only the mission protocol's re-request timers run on the
wall clock (`wall_s`): they are about the link, not the vehicle.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_io.mission import GLOBAL_FRAMES, MissionItem, MissionType
from mission_io.protocol.command import CommandServer, statustext
from mission_io.protocol.common import MISSION_MESSAGE_TYPES, Message
from mission_io.protocol.server import MissionServer, ServerSettings
from sitl.autopilot import telemetry as tm
from sitl.autopilot.camera import DistanceCamera
from sitl.autopilot.commands import register_commands
from sitl.autopilot.failsafe import FailsafeInputs, FailsafePolicy, Geofence, geofence_from_items
from sitl.autopilot.ftp import FtpServer
from sitl.autopilot.launch import LAUNCH_HEIGHT_M, plan_launch
from sitl.autopilot.mission_runner import MissionEvent, MissionRunner
from sitl.autopilot.modes import Behaviour, Flavour, ModeEntry, VehicleKind, mode_table
from sitl.autopilot.navigation import (
    NOMINAL_GLIDE_SLOPE_RAD,
    HoldHere,
    LandAt,
    NavDefaults,
    PlaneLanding,
    Procedure,
    ReturnToLaunch,
    TakeoffTo,
    Vector3,
)
from sitl.autopilot.offboard import (
    STREAM_PERIOD_MAX_S,
    Setpoint,
    SetpointError,
    SetpointStream,
    Sticks,
    actuator_target,
    attitude_target,
    manual_target,
    position_target,
    sticks_from_override,
)
from sitl.autopilot.params import ParamServer, ParamStore, param_pck_reader, param_specs
from sitl.autopilot.vehicle import (
    BatteryParams,
    ControllerFactory,
    SimVehicle,
    VehicleSetup,
    VehicleState,
    flat_terrain,
    terrain_at_home,
)
from sitl.clock import ClockSettings, SimClock
from sitl.environment import Terrain, Wind, WindParams
from sitl.errors import SettingsError
from sitl.onboard.targets import FlyTo, Idle, Loiter, NavTarget, OnboardController, Takeoff
from sitl.plants.variation import SCALE_RANGE, PlantScales

NAV_RATE_HZ = 10.0  # mode logic, mission and failsafes (ArduPilot runs its nav at 10-50 Hz)
FLAT_GROUND_ALT_M = 270.0  # AMSL, when neither a DEM nor an altitude is given
_BATTERY = {VehicleKind.PLANE: BatteryParams(cells=3, capacity_ah=2.2),
            VehicleKind.COPTER: BatteryParams(cells=6, capacity_ah=5.0),
            VehicleKind.ROVER4WS: BatteryParams(cells=14, capacity_ah=40.0)}


@dataclass(frozen=True)
class AutopilotSettings:
    """What to simulate and how it presents itself. Validated when built."""

    vehicle: VehicleKind = VehicleKind.COPTER
    flavour: Flavour = Flavour.ARDUPILOT
    system_id: int = 1
    component_id: int = 1
    home_lat_deg: float = 44.61535
    home_lon_deg: float = 7.9253
    #: AMSL; None = the terrain's height at home (FLAT_GROUND_ALT_M on flat ground). With a DEM
    #: the vehicle always starts on the ground, so an altitude is only used without one.
    home_alt_m: float | None = None
    terrain: Terrain | None = None
    wind: WindParams | None = None
    seed: int = 0
    clock: ClockSettings = field(default_factory=ClockSettings)
    yaw0_deg: float = 0.0
    #: the heading the operator put the vehicle on at home (`--home LAT,LON,ALT,HEADING`),
    #: degrees from north: its initial yaw, over `yaw0_deg`; a plane is launched on it as
    #: given (`sitl.autopilot.launch`). None: `yaw0_deg`, and a plane's launch is planned.
    home_heading_deg: float | None = None
    #: initial parameter values (name, value), applied over the flavour's defaults
    params: tuple[tuple[str, float], ...] = ()
    #: simulated seconds before the GPS has a fix (arming is refused until then)
    gps_fix_delay_s: float = 0.0
    #: stream rates (msg id, Hz) over `telemetry.DEFAULT_RATES_HZ`
    rates_hz: tuple[tuple[int, float], ...] = ()
    #: SYSTEM_TIME's unix time at boot (fixed, so runs are identical)
    unix_boot_s: float = 1_767_225_600.0  # 2026-01-01T00:00:00Z

    def __post_init__(self) -> None:
        if not isinstance(self.vehicle, VehicleKind) or not isinstance(self.flavour, Flavour):
            raise SettingsError("vehicle and flavour must be VehicleKind and Flavour values")
        for name in ("system_id", "component_id"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 255:
                raise SettingsError(f"{name} must be an integer in 1..255, got {value!r}")
        if not (-90.0 <= self.home_lat_deg <= 90.0 and -180.0 <= self.home_lon_deg <= 180.0):
            raise SettingsError(f"bad home {self.home_lat_deg}, {self.home_lon_deg}")
        if self.home_alt_m is not None and not math.isfinite(self.home_alt_m):
            raise SettingsError("home_alt_m must be finite")
        if not math.isfinite(self.yaw0_deg) or self.gps_fix_delay_s < 0:
            raise SettingsError("bad yaw0_deg or gps_fix_delay_s")
        if self.home_heading_deg is not None and not math.isfinite(self.home_heading_deg):
            raise SettingsError(f"bad home heading {self.home_heading_deg!r}")
        known = {s.name for s in param_specs(self.flavour, self.vehicle)}
        unknown = sorted(name for name, _ in self.params if name not in known)
        if unknown:
            raise SettingsError(f"unknown parameters for {self.flavour.value} "
                             f"{self.vehicle.value}: {unknown}")
        speedup = dict(self.params).get("SIM_SPEEDUP")
        if speedup is not None:  # the clock's speed-up, given as a parameter
            if self.clock.mode == "lockstep":
                raise SettingsError("SIM_SPEEDUP: lockstep has no speed-up")
            if not (math.isfinite(speedup) and speedup > 0):
                raise SettingsError(f"SIM_SPEEDUP must be > 0, not {speedup}")
            if self.clock.mode == "speedup" and speedup != self.clock.speedup:
                raise SettingsError(f"SIM_SPEEDUP {speedup:g} and a speed-up of "
                                 f"{self.clock.speedup:g}: give the speed-up once")


@dataclass(frozen=True, slots=True)
class Home:
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    ned_m: Vector3


class _Done(Procedure):
    """A procedure with nothing to do (a rover's take-off)."""

    def __init__(self, target: NavTarget) -> None:
        self._target = target
        self.done = True

    def update(self, s: VehicleState) -> NavTarget:
        return self._target


class Autopilot:
    """One simulated vehicle with its autopilot (see the module docstring)."""

    def __init__(self, settings: AutopilotSettings, *,
                 controller: OnboardController | None = None,
                 controller_factory: ControllerFactory | None = None) -> None:
        self.settings = settings
        self.kind = settings.vehicle
        self.flavour = settings.flavour
        self.system_id = settings.system_id
        self.component_id = settings.component_id
        self.modes = mode_table(self.flavour, self.kind)
        initial = dict(settings.params)
        sysid_param = "SYSID_THISMAV" if self.flavour is Flavour.ARDUPILOT else "MAV_SYS_ID"
        initial.setdefault(sysid_param, float(settings.system_id))
        self.params = ParamStore(param_specs(self.flavour, self.kind), initial)
        self.param_server = ParamServer(self.params, self.flavour)
        # ArduPilot serves its parameters as a file over MAVLink FTP, which ground stations try
        # first; PX4's parameters are not a file there (its FTP NAKs the path at once).
        self.ftp = FtpServer({"@PARAM/param.pck": param_pck_reader(self.params)}
                             if self.flavour is Flavour.ARDUPILOT else {})
        terrain = settings.terrain
        if terrain is None:
            alt = settings.home_alt_m if settings.home_alt_m is not None else FLAT_GROUND_ALT_M
            terrain = flat_terrain(settings.home_lat_deg, settings.home_lon_deg, alt)
        self.terrain = terrain_at_home(terrain, settings.home_lat_deg, settings.home_lon_deg)
        wind = (Wind(settings.wind, np.random.default_rng(settings.seed))
                if settings.wind is not None else None)
        battery = _BATTERY[self.kind]
        battery = BatteryParams(battery.cells, self.params.get("SIM_BATT_CAP_AH"),
                                battery.full_cell_v, battery.empty_cell_v,
                                battery.internal_resistance_ohm)
        self.vehicle = SimVehicle(
            VehicleSetup(self.kind, math.radians(settings.yaw0_deg
                                                 if settings.home_heading_deg is None
                                                 else settings.home_heading_deg), battery),
            self.terrain,
            wind, controller=controller, controller_factory=controller_factory)
        self.clock = SimClock(self.vehicle.dt_s, settings.clock)
        self._nav_every = max(1, round(1.0 / (NAV_RATE_HZ * self.vehicle.dt_s)))
        self.telemetry = tm.Telemetry(self, tm.initial_rates(
            self.kind, settings.clock.mode == "lockstep", dict(settings.rates_hz)))
        self.mission_server = MissionServer(ServerSettings(), on_change=self._on_mission_change)
        self.commands = CommandServer()
        self.failsafe = FailsafePolicy(self.flavour, self.kind, self.params)
        self.mode: ModeEntry = self.modes.initial
        self.armed = False
        self.crashed = False
        self.home = self._home_at(self.vehicle.state(0.0))
        self.stream = SetpointStream()
        self._bind_speedup()
        self.sticks = Sticks(throttle=0.5) if self.kind is VehicleKind.ROVER4WS else Sticks()
        self.rc_last_s: float | None = None
        self.gcs_heartbeat_s: float | None = None
        self.speed_override_m_s: float | None = None
        self._runner: MissionRunner | None = None
        self._proc: Procedure | None = None
        self._guided: Procedure | None = None
        self._target: NavTarget = Idle()
        self._last_thrust = 0.5
        params = self.vehicle.nominal_params  # what the autopilot was tuned for
        self._hover_thrust = float(getattr(params, "hover_command", 0.5))
        self._bind_plant_scales()
        self._outbox: list[Message] = []
        self._warned: set[str] = set()
        #: over the terrain at the last navigation tick (a STATUSTEXT on each change)
        self._terrain_known = True
        #: lockstep: the ODOMETRY time_usec just published, for the endpoint's gate
        self.published_stamp_us: int | None = None
        #: called with the time_usec of each stamped command (lockstep answers)
        self.on_stamp: Callable[[int], None] | None = None
        #: called when the heartbeat's content changes (mode, armed, status)
        self.on_heartbeat_change: Callable[[], None] | None = None
        self._mission_state = mavlink.MISSION_STATE_NO_MISSION
        self.camera = DistanceCamera()
        #: why the plane's launch was refused ("" if it was not; cleared on disarming)
        self._launch_refused = ""
        register_commands(self)
        self.telemetry.provide(self.commands)

    def _bind_speedup(self) -> None:
        """SIM_SPEEDUP (ArduPilot SITL's name) is the clock's speed-up: it reads the clock, and
        a PARAM_SET changes the speed-up at run time (refused in lockstep, which has none)."""
        initial = dict(self.settings.params).get("SIM_SPEEDUP")
        if initial is not None:
            self.clock.set_speedup(initial)
        self._speedup_changed()
        if "SIM_SPEEDUP" not in self.params:
            return
        self.params.set("SIM_SPEEDUP", self.clock.speedup)

        def check(value: float) -> None:
            if self.settings.clock.mode == "lockstep":
                raise SettingsError("SIM_SPEEDUP: no speed-up in lockstep")
            if not value > 0:
                raise SettingsError(f"SIM_SPEEDUP must be > 0, not {value:g}")

        def changed(name: str, value: float) -> None:
            if name == "SIM_SPEEDUP" and value != self.clock.speedup:
                self.clock.set_speedup(value)
                self._speedup_changed()

        self.params.guard("SIM_SPEEDUP", check)
        self.params.on_change(changed)

    def _bind_plant_scales(self) -> None:
        """SIM_MASS_SCALE and SIM_AERO_SCALE: the plant's mass and aerodynamics multiplied
        (`sitl.plants.variation` says what each means per vehicle), from boot or at once on a
        PARAM_SET, in flight too; the onboard controller keeps the nominal model."""
        params = self.params

        def scales(name: str, value: float) -> PlantScales:
            mass = value if name == "SIM_MASS_SCALE" else params.get("SIM_MASS_SCALE")
            aero = value if name == "SIM_AERO_SCALE" else params.get("SIM_AERO_SCALE")
            return PlantScales(mass, aero)

        def check(name: str) -> Callable[[float], None]:
            def run(value: float) -> None:
                try:
                    scales(name, value)
                except SettingsError:
                    lo, hi = SCALE_RANGE  # short: a STATUSTEXT holds 50 characters
                    raise SettingsError(f"{name} must be in {lo:g}..{hi:g}, not {value:g}") \
                        from None
            return run

        def changed(name: str, value: float) -> None:
            if name in ("SIM_MASS_SCALE", "SIM_AERO_SCALE"):
                self.vehicle.set_scales(scales(name, value))

        for name in ("SIM_MASS_SCALE", "SIM_AERO_SCALE"):
            check(name)(params.get(name))  # a boot value out of range is refused here
            params.guard(name, check(name))
        self.vehicle.set_scales(scales("", 0.0))
        params.on_change(changed)

    def _speedup_changed(self) -> None:
        # PX4's "> 2 Hz" is of the sender's clock: a ground station at a speed-up K streams K
        # times slower in simulated time (in lockstep the companion answers every state anyway).
        self.stream.period_max_s = STREAM_PERIOD_MAX_S * self.clock.speedup

    # ===================================================================== views

    @property
    def streams(self) -> tm.StreamScheduler:
        """The telemetry streams and their rates (SET_MESSAGE_INTERVAL)."""
        return self.telemetry.streams

    @property
    def geofence(self) -> Geofence:
        """The zones of the uploaded FENCE list."""
        return self.failsafe.geofence

    @property
    def fence_breached(self) -> bool:
        return self.failsafe.fence_breached

    @property
    def time_s(self) -> float:
        return self.clock.time_s

    def state(self) -> VehicleState:
        return self.vehicle.state(self.clock.time_s)

    @property
    def behaviour(self) -> Behaviour:
        return self.mode.behaviour

    @property
    def target(self) -> NavTarget:
        return self._target

    @property
    def runner(self) -> MissionRunner | None:
        return self._runner

    def heartbeat_fields(self) -> dict[str, int]:
        """mav_type, autopilot, base_mode, custom_mode, system_status of our HEARTBEAT."""
        return self.telemetry.heartbeat_fields()

    def heartbeat_message(self) -> Message:
        return self.telemetry.heartbeat_message()

    def landed_state(self) -> int:
        if self.kind is VehicleKind.ROVER4WS:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        on_ground = self.vehicle.on_ground
        taking_off = isinstance(self._active_procedure(), TakeoffTo)
        landing = self._landing()
        if on_ground:
            if self.armed and taking_off:
                return mavlink.MAV_LANDED_STATE_TAKEOFF
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if landing:
            return mavlink.MAV_LANDED_STATE_LANDING
        if taking_off:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def _active_procedure(self) -> Procedure | None:
        b = self.behaviour
        if b is Behaviour.GUIDED:
            return self._guided
        if b is Behaviour.AUTO:
            return self._runner._proc if self._runner is not None else None
        return self._proc

    def _landing(self) -> bool:
        proc = self._active_procedure()
        if isinstance(proc, LandAt | PlaneLanding):
            return True
        return isinstance(proc, ReturnToLaunch) and proc.landing

    # ===================================================================== geometry

    def _home_at(self, s: VehicleState) -> Home:
        return Home(s.lat_deg, s.lon_deg, s.alt_amsl_m, s.position_ned_m)

    def ground_down_m(self, north_m: float, east_m: float) -> float:
        return self.vehicle.ground_down_m(north_m, east_m)

    def global_to_ned(self, frame: int, lat_deg: float, lon_deg: float,
                      alt_m: float) -> Vector3:
        """A global position (MAV_FRAME 0/5 AMSL, 3/6 above home, 10/11 above terrain) in local
        NED; the rover's down is always the ground's."""
        n, e = self.terrain.frame.from_geodetic(lat_deg, lon_deg)
        if self.kind is VehicleKind.ROVER4WS:
            return n, e, self.ground_down_m(n, e)
        if frame in (mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                     mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
            return n, e, self.ground_down_m(n, e) - alt_m
        if frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                     mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            return n, e, self.home.ned_m[2] - alt_m
        return n, e, self.terrain.frame.origin_alt_m - alt_m

    def item_position(self, item: MissionItem, s: VehicleState) -> Vector3:
        """A mission item's position in NED (MissionContext); lat = lon = 0 means here."""
        here = s.position_ned_m
        if item.frame in GLOBAL_FRAMES:
            if item.x == 0 and item.y == 0:
                n, e = here[0], here[1]
                lat, lon = s.lat_deg, s.lon_deg
            else:
                lat, lon = item.x, item.y
            n, e, d = self.global_to_ned(item.frame, lat, lon, item.z)
            return n, e, d
        if item.frame == mavlink.MAV_FRAME_LOCAL_NED:
            d = item.z if self.kind is not VehicleKind.ROVER4WS else self.ground_down_m(
                item.x, item.y)
            return item.x, item.y, d
        return here

    @property
    def defaults(self) -> NavDefaults:
        p = self.params
        kind = self.kind
        if self.flavour is Flavour.ARDUPILOT:
            if kind is VehicleKind.PLANE:
                speed, radius = p.get("AIRSPEED_CRUISE"), p.get("WP_RADIUS")
                loiter = p.get("WP_LOITER_RAD")
            elif kind is VehicleKind.COPTER:
                speed, radius = p.get("WPNAV_SPEED") / 100.0, p.get("WPNAV_RADIUS") / 100.0
                loiter = p.get("CIRCLE_RADIUS") / 100.0
            else:
                speed = p.get("WP_SPEED") or p.get("CRUISE_SPEED")
                radius, loiter = p.get("WP_RADIUS"), 2.0
        else:
            radius, loiter = p.get("NAV_ACC_RAD"), p.get("NAV_LOITER_RAD")
            speed = {VehicleKind.PLANE: p.get_or("FW_AIRSPD_TRIM", 12.0),
                     VehicleKind.COPTER: p.get_or("MPC_XY_CRUISE", 5.0),
                     VehicleKind.ROVER4WS: p.get_or("GND_SPEED_TRIM", 1.0)}[kind]
        if self.speed_override_m_s is not None:
            speed = self.speed_override_m_s
        speed = max(speed, 0.1)
        l1 = 0.0
        if kind is VehicleKind.PLANE:
            # AP_L1_Control: L1 = damping * period * V / pi (NAVL1_DAMPING 0.75); PX4's
            # FW_L1_PERIOD where it has one, its 20 s default otherwise
            period = p.get_or("NAVL1_PERIOD", p.get_or("FW_L1_PERIOD", 20.0))
            l1 = 0.75 * period * speed / math.pi
        return NavDefaults(kind, speed, max(radius, 0.1), max(loiter, 1.0), l1)

    def takeoff_altitude_m(self) -> float:
        """Default take-off altitude above home: PX4 MIS_TAKEOFF_ALT; ArduPlane TKOFF_ALT;
        ArduCopter PILOT_TKOFF_ALT (or 2.5 m)."""
        p = self.params
        if self.flavour is Flavour.PX4:
            return p.get("MIS_TAKEOFF_ALT")
        if self.kind is VehicleKind.PLANE:
            return p.get("TKOFF_ALT")
        return p.get_or("PILOT_TKOFF_ALT", 0.0) or 2.5

    # -- procedures (MissionContext) -----------------------------------------------------------

    def _hold(self, s: VehicleState, at_ned_m: Vector3 | None = None) -> HoldHere:
        """Hold (hover, stop, loiter) at `at_ned_m`, or where the vehicle is, facing its way."""
        return HoldHere(s.position_ned_m if at_ned_m is None else at_ned_m, s.yaw_rad, self.kind,
                        self.defaults.loiter_radius_m)

    def _done_here(self, s: VehicleState) -> Procedure:
        """A finished procedure that holds where the vehicle is."""
        hold = self._hold(s)
        return _Done(hold.update(s))

    def takeoff_procedure(self, s: VehicleState, altitude_down_m: float,
                          pitch_min_rad: float | None = None) -> Procedure:
        """Climb to `altitude_down_m`; a plane's pitch at least `pitch_min_rad` (NAV_TAKEOFF
        param1), else ArduPlane's TKOFF_LVL_PITCH / PX4's FW_TKO_PITCH_MIN."""
        here = s.position_ned_m
        if self.kind is VehicleKind.ROVER4WS or (not s.on_ground
                                                 and here[2] <= altitude_down_m + 0.5):
            return self._done_here(s)  # a rover, or already up there (ArduPilot skips it)
        if pitch_min_rad is None and self.kind is VehicleKind.PLANE:
            p = self.params
            pitch_min_rad = math.radians(p.get_or("TKOFF_LVL_PITCH",
                                                  p.get_or("FW_TKO_PITCH_MIN", 10.0)))
        return TakeoffTo(here, altitude_down_m, self.kind, pitch_min_rad)

    def land_procedure(self, s: VehicleState, position_ned_m: Vector3,
                       origin_ned_m: Vector3 | None = None) -> Procedure:
        """Land at `position_ned_m`. A plane flies its final approach from `origin_ned_m` (the
        previous waypoint, with its altitude; None: from where it is), `PlaneLanding`; asked
        to land where it is (LAND mode), it lands ahead on its course, a NOMINAL_GLIDE_SLOPE
        away."""
        n, e = position_ned_m[0], position_ned_m[1]
        if self.kind is VehicleKind.ROVER4WS:
            return self._done_here(s)
        if self.kind is VehicleKind.PLANE:
            here = s.position_ned_m
            if origin_ned_m is None:
                if math.hypot(n - here[0], e - here[1]) < 1.0:
                    vn, ve, _ = s.velocity_ned_m_s
                    course = math.atan2(ve, vn) if math.hypot(vn, ve) > 1.0 else s.yaw_rad
                    ahead = max(s.height_agl_m, 0.0) / math.tan(NOMINAL_GLIDE_SLOPE_RAD)
                    n, e = here[0] + ahead * math.cos(course), here[1] + ahead * math.sin(course)
                origin_ned_m = here
            ground = self.ground_down_m(n, e)
            flare_alt = self.params.get_or("LAND_FLARE_ALT", math.nan)
            flare_sec = self.params.get_or("LAND_FLARE_SEC", math.nan)
            return PlaneLanding((n, e, ground), ground, origin_ned_m, self.defaults,
                                None if math.isnan(flare_alt) else flare_alt,
                                None if math.isnan(flare_sec) else flare_sec)
        ground = self.ground_down_m(n, e)
        return LandAt((n, e, ground), ground)

    def rtl_procedure(self, s: VehicleState) -> Procedure:
        p = self.params
        home = self.home.ned_m
        kind = self.kind
        speed = self.defaults.cruise_speed_m_s
        if self.flavour is Flavour.ARDUPILOT:
            if kind is VehicleKind.COPTER:
                alt = p.get("RTL_ALT") / 100.0
                if p.get("RTL_SPEED") > 0:
                    speed = p.get("RTL_SPEED") / 100.0
            elif kind is VehicleKind.PLANE:
                alt_cm = p.get("ALT_HOLD_RTL")
                alt = (home[2] - s.position_ned_m[2]) if alt_cm < 0 else alt_cm / 100.0
            else:
                alt = 0.0
                if p.get("RTL_SPEED") > 0:
                    speed = p.get("RTL_SPEED")
            land = kind is VehicleKind.COPTER and p.get("RTL_ALT_FINAL") <= 0
        else:
            alt = p.get("RTL_RETURN_ALT")
            land = kind is VehicleKind.COPTER and p.get("RTL_LAND_DELAY") >= 0
        return ReturnToLaunch(home, home[2] - alt, self.ground_down_m(home[0], home[1]),
                              self.defaults, speed, land)

    def set_home_here(self, s: VehicleState) -> None:
        self.set_home(self._home_at(s))

    def set_home(self, home: Home) -> None:
        self.home = home
        if self.flavour is Flavour.ARDUPILOT:
            self._patch_home_item()
        self._outbox.append(self.telemetry.home_position())

    # ===================================================================== messages in

    def on_message(self, msg: Message, wall_s: float) -> list[Message]:
        kind = msg.get_type()
        handler = _HANDLERS.get(kind)
        if handler is None:
            if kind in MISSION_MESSAGE_TYPES:
                replies = self.mission_server.on_message(msg, wall_s)
            else:
                return []
        else:
            replies = handler(self, msg, wall_s)
        if self._outbox:
            replies = replies + self._outbox
            self._outbox = []
        return replies

    def _on_heartbeat(self, msg: Message, wall_s: float) -> list[Message]:
        # A ground station or companion (anything that is not an autopilot) keeps the
        # GCS failsafe quiet.
        if msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID and msg.get_srcSystem() != \
                self.system_id:
            self.gcs_heartbeat_s = self.time_s
        return []

    def _on_command(self, msg: Message, wall_s: float) -> list[Message]:
        return self.commands.on_message(msg)

    def _on_param(self, msg: Message, wall_s: float) -> list[Message]:
        replies, problem = self.param_server.handle(msg)
        if problem:
            replies = [*replies, statustext(mavlink.MAV_SEVERITY_WARNING, problem)]
        return replies

    def _on_ftp(self, msg: Message, wall_s: float) -> list[Message]:
        return self.ftp.on_message(msg)

    def _on_mission_set_current(self, msg: Message, wall_s: float) -> list[Message]:
        self.set_mission_current(int(msg.seq))
        return [self.mission_current_message()]

    def _on_timesync(self, msg: Message, wall_s: float) -> list[Message]:
        if msg.tc1 != 0:
            return []  # a reply to someone else's request
        return [mavlink.MAVLink_timesync_message(self.clock.time_usec * 1000, msg.ts1)]

    def _on_system_time(self, msg: Message, wall_s: float) -> list[Message]:
        # The stamp-only lockstep answer: a zero Unix time (ArduPilot and PX4 ignore it) and
        # the answered state's time; any other SYSTEM_TIME is a clock, not an answer.
        if msg.time_unix_usec == 0 and self.on_stamp is not None:
            self.on_stamp(int(msg.time_boot_ms) * 1000)
        return []

    def _on_set_mode(self, msg: Message, wall_s: float) -> list[Message]:
        entry = self.modes.by_number(int(msg.custom_mode))
        if entry is None:
            return [statustext(mavlink.MAV_SEVERITY_WARNING,
                               f"Unknown mode {msg.custom_mode}")]
        problem = self.set_mode(entry)
        return [statustext(mavlink.MAV_SEVERITY_WARNING, problem)] if problem else []

    def _on_setpoint(self, msg: Message, wall_s: float) -> list[Message]:
        s = self.state()
        kind = msg.get_type()
        try:
            if kind == "SET_ATTITUDE_TARGET":
                setpoint = attitude_target(msg, s, self._last_thrust)
                self._last_thrust = getattr(setpoint.target, "thrust", self._last_thrust)
            elif kind == "SET_ACTUATOR_CONTROL_TARGET":
                setpoint = actuator_target(msg)
            else:
                setpoint = position_target(msg, s, self.global_to_ned)
        except SetpointError as exc:
            replies = self._warn_once(str(exc))
        else:
            self._apply_setpoint(setpoint)
            replies = []
        # a lockstep answer even when unusable: the controller did answer that state
        if self.on_stamp is not None:
            self.on_stamp(int(msg.time_usec) if kind == "SET_ACTUATOR_CONTROL_TARGET"
                          else int(msg.time_boot_ms) * 1000)
        return replies

    def _apply_setpoint(self, setpoint: Setpoint) -> None:
        self.stream.add(setpoint, self.time_s)
        if self.behaviour is Behaviour.GUIDED:
            self.failsafe.clear("offboard")
            self._guided = None
            if self.armed and not self.crashed:
                self._target = setpoint.target

    def _on_rc_override(self, msg: Message, wall_s: float) -> list[Message]:
        self.sticks = sticks_from_override(msg, self.sticks)
        self.rc_last_s = self.time_s
        self.failsafe.clear("rc")
        if self.mode.manual_input and self.armed and not self.crashed:
            self._target = manual_target(self.kind, self.behaviour, self.sticks, self.state(),
                                         self._hover_thrust)
        return []

    def _warn_once(self, text: str) -> list[Message]:
        if text in self._warned:
            return []
        self._warned.add(text)
        return [statustext(mavlink.MAV_SEVERITY_WARNING, text)]

    # ===================================================================== missions

    def _on_mission_change(self, mtype: MissionType, items: tuple[MissionItem, ...]) -> None:
        if mtype is MissionType.MISSION:
            if self.flavour is Flavour.ARDUPILOT and items:
                self._patch_home_item()
                items = self.mission_server.stored[MissionType.MISSION]
            first = 1 if self.flavour is Flavour.ARDUPILOT else 0
            self._runner = MissionRunner(items, first, self) if len(items) > first else None
            self.mission_server.current_seq = first if self._runner is not None else 0
            self._mission_state = (mavlink.MISSION_STATE_NOT_STARTED if self._runner is not None
                                   else mavlink.MISSION_STATE_NO_MISSION)
            if self.behaviour is Behaviour.AUTO:
                if self._runner is None:
                    self._enter(self.modes.for_behaviour(Behaviour.HOLD))
                else:
                    self._start_runner(None)
        elif mtype is MissionType.FENCE:
            frame = self.terrain.frame
            self.failsafe.geofence, problem = geofence_from_items(items, frame.from_geodetic)
            if problem:
                self._outbox.append(statustext(mavlink.MAV_SEVERITY_WARNING, problem))

    def _patch_home_item(self) -> None:
        """ArduPilot keeps home in mission item 0 and overwrites whatever was uploaded there."""
        items = self.mission_server.stored[MissionType.MISSION]
        if not items:
            return
        home = self.home
        item0 = MissionItem(0, mavlink.MAV_FRAME_GLOBAL, 16, current=items[0].current,
                            autocontinue=1, x=round(home.lat_deg * 1e7) / 1e7,
                            y=round(home.lon_deg * 1e7) / 1e7, z=float(np.float32(
                                home.alt_amsl_m)))
        self.mission_server.stored[MissionType.MISSION] = (item0, *items[1:])

    def mission_current_message(self) -> Message:
        runner = self._runner
        total = len(self.mission_server.stored[MissionType.MISSION])
        seq = runner.current_seq if runner is not None else self.mission_server.current_seq
        if runner is not None and runner.finished:
            seq = max(len(runner.items) - 1, 0)
        return tm.mission_current(seq, total, self._mission_state,
                                  self.behaviour is Behaviour.AUTO)

    def set_mission_current(self, seq: int) -> bool:
        runner = self._runner
        if runner is None or not 0 <= seq < len(runner.items):
            return False
        self._mission_events(runner.set_current(seq))
        if self.behaviour is Behaviour.AUTO:
            self._target = self._navigate_auto(self.state())
        return True

    def _start_runner(self, seq: int | None) -> None:
        runner = self._runner
        assert runner is not None
        if seq is None and not runner.finished and self._mission_state in (
                mavlink.MISSION_STATE_ACTIVE, mavlink.MISSION_STATE_PAUSED):
            events = runner.set_current(runner.current_seq)  # resume (ArduPilot MIS_RESTART 0)
        else:
            events = runner.restart(seq)
        self._mission_state = mavlink.MISSION_STATE_ACTIVE
        self._mission_events(events)

    def _mission_events(self, events: list[MissionEvent]) -> None:
        for event in events:
            if event.kind == "reached":
                self._outbox.append(mavlink.MAVLink_mission_item_reached_message(event.seq))
            elif event.kind == "current":
                self.mission_server.current_seq = event.seq
                self._outbox.append(self.mission_current_message())
            elif event.kind == "landed":
                self._disarm_after_landing()
            elif event.kind == "camera":
                self.set_camera_trigger_distance(event.value, event.trigger)
            elif event.kind == "done":
                self._mission_state = mavlink.MISSION_STATE_COMPLETE
                self._outbox.append(self.mission_current_message())

    def set_camera_trigger_distance(self, distance_m: float, trigger_now: bool) -> None:
        """DO_SET_CAM_TRIGG_DIST (a mission item or a command): photos every `distance_m`."""
        clock = self.clock
        self._outbox.extend(self.camera.set_trigger_distance(
            distance_m, trigger_now, self.state(), self.home.alt_amsl_m,
            self._unix_usec(), clock.time_usec))

    def _unix_usec(self) -> int:
        return round(self.settings.unix_boot_s * 1e6) + self.clock.time_usec

    # ===================================================================== modes

    def set_mode(self, entry: ModeEntry, reason: str = "") -> str:
        """Switch to a mode; returns "" or why it was refused (for a STATUSTEXT)."""
        b = entry.behaviour
        if b is Behaviour.GUIDED and self.flavour is Flavour.PX4 and \
                not self.stream.streaming(self.time_s):
            return "Switching to Offboard rejected: no setpoints (stream them at > 2 Hz)"
        if b is Behaviour.AUTO and self._runner is None:
            return f"Mode change to {entry.name} failed: no mission"
        if b is Behaviour.TAKEOFF and self.kind is VehicleKind.ROVER4WS:
            return "Take-off is not possible for a rover"
        self._enter(entry)
        if reason:
            self._outbox.append(statustext(mavlink.MAV_SEVERITY_WARNING, reason))
        return ""

    def _enter(self, entry: ModeEntry) -> None:
        previous = self.mode
        self.mode = entry
        b = entry.behaviour
        s = self.state()
        here = s.position_ned_m
        self._proc = None
        if b is Behaviour.HOLD or b is Behaviour.CIRCLE or b is Behaviour.READY:
            self._proc = self._hold(s)
        elif b is Behaviour.RTL:
            self._proc = self.rtl_procedure(s)
        elif b is Behaviour.LAND:
            self._proc = self.land_procedure(s, here)
        elif b is Behaviour.TAKEOFF:
            self._proc = self.takeoff_procedure(s, self.home.ned_m[2] - self.takeoff_altitude_m())
        elif b is Behaviour.GUIDED:
            latest = self.stream.latest
            fresh = latest is not None and self.stream.age_s(self.time_s) <= 1.0
            self._guided = None if fresh else self._hold(s)
            self.failsafe.clear("offboard")
        elif b is Behaviour.AUTO and self._runner is not None:
            self._start_runner(None)
        if previous.behaviour is Behaviour.AUTO and b is not Behaviour.AUTO and \
                self._mission_state == mavlink.MISSION_STATE_ACTIVE:
            self._mission_state = mavlink.MISSION_STATE_PAUSED
        if previous != entry:
            self.vehicle.controller.reset()
        self._target = self._navigate(s)
        self._heartbeat_changed()

    def _heartbeat_changed(self) -> None:
        if self.on_heartbeat_change is not None:
            self.on_heartbeat_change()

    def _switch(self, behaviour: Behaviour, reason: str) -> None:
        """The autopilot's own mode change (failsafe, end of mission)."""
        if not self.modes.has(behaviour):
            behaviour = Behaviour.HOLD
        entry = self.modes.for_behaviour(behaviour)
        self._outbox.append(statustext(mavlink.MAV_SEVERITY_WARNING, reason))
        self._enter(entry)

    # -- for the command handlers ------------------------------------------------------------

    def run_procedure(self, proc: Procedure, mode: ModeEntry | None = None) -> None:
        """Fly `proc` now: in GUIDED as the guided task (replacing any setpoint), otherwise as
        the current mode's procedure; `mode` switches to that mode first."""
        if mode is not None:
            self._enter(mode)
        if self.behaviour is Behaviour.GUIDED:
            self._guided = proc
            self.stream.clear()
        else:
            self._proc = proc
        self._target = proc.update(self.state())

    def start_mission(self, first_seq: int | None) -> None:
        """MAV_CMD_MISSION_START (in AUTO): from `first_seq` or the first item."""
        self._start_runner(first_seq)
        self._target = self._navigate(self.state())

    def active_goto(self) -> list[Procedure]:
        """The procedures a DO_CHANGE_SPEED applies to now."""
        runner = self._runner
        procs = [self._guided, self._proc, runner._proc if runner is not None else None]
        return [p for p in procs if p is not None]

    def home_position_message(self) -> Message:
        return self.telemetry.home_position()

    # ===================================================================== arming

    def arm_problem(self) -> str:
        """Why arming is refused now ("" if it is not). ArduPilot's PreArm/Arm texts, PX4's
        "Arming denied"."""
        ap = self.flavour is Flavour.ARDUPILOT
        if self.crashed:
            return "PreArm: Crashed" if ap else "Arming denied: vehicle crashed"
        if self.time_s < self.settings.gps_fix_delay_s:
            return ("PreArm: GPS 1: Bad fix" if ap
                    else "Arming denied: no valid global position")
        if not self.mode.can_arm:
            return "Arm: Mode not armable" if ap else "Arming denied: flight mode not armable"
        if self.behaviour is Behaviour.GUIDED and not ap and \
                not self.stream.streaming(self.time_s):
            return "Arming denied: no offboard signal"
        if ap and self.params.get("ARMING_CHECK") == 0:
            return ""
        if self.failsafe.battery_low_for_arming(self.vehicle.battery):
            return "PreArm: Battery 1 low" if ap else "Arming denied: low battery"
        fs = self.failsafe
        if fs.fence_enabled() and fs.fence_breached_at(self.state().position_ned_m,
                                                       self.home.ned_m):
            return ("PreArm: Vehicle outside fence" if ap
                    else "Arming denied: vehicle outside geofence")
        return ""

    def arm(self, force: bool = False) -> str:
        if self.armed:
            return ""
        problem = "" if force else self.arm_problem()
        if problem:
            return problem
        self.armed = True
        # ArduPilot and PX4 both (re)set home where the vehicle arms.
        self.set_home(self._home_at(self.state()))
        self.vehicle.controller.reset()
        self._target = self._navigate(self.state())
        self._heartbeat_changed()
        return ""

    def disarm(self, force: bool = False, reason: str = "") -> str:
        if not self.armed:
            return ""
        if not force and not self.vehicle.on_ground:
            return "Disarm denied: in flight" if self.flavour is Flavour.PX4 else \
                "Disarm: not landed"
        self.armed = False
        self._target = Idle()
        if reason:
            self._outbox.append(statustext(mavlink.MAV_SEVERITY_INFO, reason))
        self._heartbeat_changed()
        return ""

    def _disarm_after_landing(self) -> None:
        # ArduCopter LAND and PX4 (COM_DISARM_LAND) disarm once landed.
        self.disarm(reason="Landed, disarming" if self.flavour is Flavour.PX4 else
                    "Disarming motors")

    # ===================================================================== the step

    def step(self) -> list[Message]:
        """Advance one plant step; returns what to send."""
        clock = self.clock
        t = clock.time_s
        if self.camera.active:  # a photo where the last step left the vehicle, stamped now
            self._outbox.extend(self.camera.update(self.state(), self.home.alt_amsl_m,
                                                   self._unix_usec(), clock.time_usec))
        if clock.steps % self._nav_every == 0:
            self._nav_tick(t)
        events = self.vehicle.step(t, self._target, self.armed)
        for event in events:
            if event.startswith("crash"):
                self._on_crash()
        clock.tick()
        self.published_stamp_us = None
        out = self._outbox
        self._outbox = []
        if self.telemetry.collect(clock.time_usec, out) and \
                self.settings.clock.mode == "lockstep":
            self.published_stamp_us = clock.time_usec
        return out

    def _on_crash(self) -> None:
        self.crashed = True
        self._outbox.append(statustext(mavlink.MAV_SEVERITY_EMERGENCY,
                                       self.vehicle.crash_message or "CRASH"))
        self.armed = False
        self._target = Idle()
        self._heartbeat_changed()

    def _nav_tick(self, t: float) -> None:
        s = self.vehicle.state(t)
        if s.terrain_known != self._terrain_known:
            self._terrain_known = s.terrain_known
            self._outbox.append(
                statustext(mavlink.MAV_SEVERITY_INFO, "Terrain: back over the DEM")
                if s.terrain_known else
                statustext(mavlink.MAV_SEVERITY_WARNING,
                           f"Terrain: off the DEM, using ground {s.ground_amsl_m:.0f} m AMSL"))
        self._check_failsafes(s)
        self._target = self._navigate(s)
        if self.kind is VehicleKind.PLANE and self.armed and self.vehicle.on_ground and \
                not self.crashed and (isinstance(self._target, Takeoff) or (
                    self.behaviour is Behaviour.AUTO
                    and isinstance(self._target, FlyTo | Loiter))):
            self._hand_launch(s)
        elif not self.armed:
            self._launch_refused = ""

    def _hand_launch(self, s: VehicleState) -> None:
        """ArduPlane's hand launch: throw it and climb out, in the direction and climb that
        `sitl.autopilot.launch` plans against the terrain ahead (refused: said once, and the
        plane stays on the ground until disarmed)."""
        if self._launch_refused:
            return
        wanted, given = self._wanted_launch_heading(s)
        n, e, _ = s.position_ned_m
        plan = plan_launch(self.terrain.height_m, n, e, wanted, given, self._climb_height_m(s))
        if plan.refused:
            self._launch_refused = plan.reason
            self._outbox.append(statustext(mavlink.MAV_SEVERITY_WARNING, plan.reason))
            return
        if plan.turned:
            self._outbox.append(statustext(
                mavlink.MAV_SEVERITY_INFO,
                f"Takeoff: launching on {math.degrees(plan.heading_rad) % 360:.0f} deg "
                "(rising ground)"))
        self.vehicle.hand_launch(self.defaults.cruise_speed_m_s, plan.heading_rad,
                                 plan.flight_path_rad, LAUNCH_HEIGHT_M)

    def _wanted_launch_heading(self, s: VehicleState) -> tuple[float, bool]:
        """The launch heading before the terrain check, and whether the operator gave it:
        theirs; else towards NAV_TAKEOFF's position, or the next positional item (AUTO), or
        the target; else the way the plane stands."""
        if self.settings.home_heading_deg is not None:
            return math.radians(self.settings.home_heading_deg), True
        here = s.position_ned_m
        toward: Vector3 | None = None
        runner = self._runner
        if self.behaviour is Behaviour.AUTO and runner is not None and \
                runner.current_seq < len(runner.items):
            item = runner.items[runner.current_seq]
            if item.command == mavlink.MAV_CMD_NAV_TAKEOFF:
                if item.frame in GLOBAL_FRAMES and (item.x != 0 or item.y != 0):
                    toward = self.item_position(item, s)
                if toward is None or math.hypot(toward[0] - here[0],
                                                toward[1] - here[1]) < 10.0:
                    toward = runner.next_nav_position(item.seq, s)
        target = self._target
        if toward is None and isinstance(target, FlyTo):
            toward = target.target_ned_m
        elif toward is None and isinstance(target, Loiter):
            toward = target.center_ned_m
        if toward is None or math.hypot(toward[0] - here[0], toward[1] - here[1]) < 1.0:
            return s.yaw_rad, False
        return math.atan2(toward[1] - here[1], toward[0] - here[0]), False

    def _climb_height_m(self, s: VehicleState) -> float:
        """How high above the ground the take-off climbs (the launch checks the ground over
        the distance that takes)."""
        proc = self._active_procedure()
        n, e, _ = s.position_ned_m
        if isinstance(proc, TakeoffTo):
            return max(self.ground_down_m(n, e) - proc.altitude_down_m, 0.0)
        return self.takeoff_altitude_m()

    def _navigate(self, s: VehicleState) -> NavTarget:
        if self.crashed or not self.armed:
            return Idle()
        b = self.behaviour
        if self.mode.manual_input:
            return manual_target(self.kind, b, self.sticks, s, self._hover_thrust)
        if b is Behaviour.GUIDED:
            return self._navigate_guided(s)
        if b is Behaviour.AUTO:
            return self._navigate_auto(s)
        proc = self._proc
        if proc is None:
            proc = self._proc = self._hold(s)
        target = proc.update(s)
        if proc.done:
            if b is Behaviour.TAKEOFF:
                # PX4 AUTO.TAKEOFF -> AUTO.LOITER; ArduPlane TAKEOFF -> loiter at altitude
                self._enter(self.modes.for_behaviour(Behaviour.HOLD))
                if isinstance(proc, TakeoffTo):
                    self._proc = self._hold(s, proc.top_ned_m)
                    self._target = self._proc.update(s)
                return self._target
            if b is Behaviour.LAND or (b is Behaviour.RTL and isinstance(proc, ReturnToLaunch)
                                       and proc.landing):
                self._disarm_after_landing()
                return Idle()
        return target

    def _navigate_guided(self, s: VehicleState) -> NavTarget:
        guided = self._guided
        if guided is not None:
            target = guided.update(s)
            if guided.done and isinstance(guided, TakeoffTo):
                self._guided = self._hold(s, guided.top_ned_m)
            return target
        latest = self.stream.latest
        if latest is None:
            self._guided = self._hold(s)
            return self._guided.update(s)
        return latest.target

    def _navigate_auto(self, s: VehicleState) -> NavTarget:
        runner = self._runner
        if runner is None:
            return self._hold(s).update(s)
        was_finished = runner.finished
        target, events = runner.update(s)
        self._mission_events(events)
        if not self.armed:  # the mission landed and disarmed
            return Idle()
        if target is not None:
            return target
        if not was_finished:
            return self._mission_complete(s)
        proc = self._proc
        if proc is None:
            proc = self._proc = self._hold(s)
        return proc.update(s)

    def _mission_complete(self, s: VehicleState) -> NavTarget:
        # ArduPlane: "Mission complete, changing mode to RTL"; ArduRover MIS_DONE_BEHAVE 0:
        # HOLD; ArduCopter and PX4 stay in the mission mode and hold where they are.
        if self.flavour is Flavour.ARDUPILOT and self.kind is VehicleKind.PLANE:
            self._switch(Behaviour.RTL, "Mission complete, changing mode to RTL")
            return self._target
        if self.flavour is Flavour.ARDUPILOT and self.kind is VehicleKind.ROVER4WS:
            self._switch(Behaviour.HOLD, "Mission Complete")
            return self._target
        self._outbox.append(statustext(mavlink.MAV_SEVERITY_INFO, "Mission finished"))
        self._proc = self._hold(s)
        return self._proc.update(s)

    # ===================================================================== failsafes

    def _check_failsafes(self, s: VehicleState) -> None:
        """Ask the failsafe policy what fires at this tick and carry it out."""
        t = s.time_s
        latest = self.stream.latest
        fs = self.failsafe
        actions = fs.decide(FailsafeInputs(
            armed=self.armed,
            in_offboard=self.behaviour is Behaviour.GUIDED and self.armed and self._guided is None,
            setpoint_age_s=self.stream.age_s(t),
            setpoint_times_out=latest is not None and not latest.persistent,
            gcs_heartbeat_age_s=None if self.gcs_heartbeat_s is None else t - self.gcs_heartbeat_s,
            rc_age_s=math.inf if self.rc_last_s is None else t - self.rc_last_s,
            manual_flying=(self.armed and self.mode.manual_input
                           and (not self.vehicle.on_ground or self.kind is VehicleKind.ROVER4WS)),
            rc_checked=self.kind is not VehicleKind.ROVER4WS or self.rc_last_s is not None,
            position_ned_m=s.position_ned_m, home_ned_m=self.home.ned_m,
            battery=self.vehicle.battery))
        for act in actions:
            if act.hold_in_mode:
                self._guided = self._hold(s)
                self._outbox.append(statustext(mavlink.MAV_SEVERITY_WARNING, act.reason))
                continue
            behaviour = fs.resolve(act, armed=self.armed, current=self.behaviour,
                                   has_land=self.modes.has(Behaviour.LAND))
            if behaviour is None:
                self._outbox.append(statustext(mavlink.MAV_SEVERITY_WARNING, act.reason))
            else:
                self._switch(behaviour, act.reason)
        if fs.active_changed():
            self._heartbeat_changed()

    # ===================================================================== telemetry

    def autopilot_version(self) -> Message:
        return self.telemetry.autopilot_version()


_HANDLERS: dict[str, Callable[[Autopilot, Message, float], list[Message]]] = {
    "HEARTBEAT": Autopilot._on_heartbeat,
    "COMMAND_LONG": Autopilot._on_command,
    "COMMAND_INT": Autopilot._on_command,
    "PARAM_REQUEST_LIST": Autopilot._on_param,
    "PARAM_REQUEST_READ": Autopilot._on_param,
    "PARAM_SET": Autopilot._on_param,
    "MISSION_SET_CURRENT": Autopilot._on_mission_set_current,
    "TIMESYNC": Autopilot._on_timesync,
    "SYSTEM_TIME": Autopilot._on_system_time,
    "SET_MODE": Autopilot._on_set_mode,
    "SET_POSITION_TARGET_LOCAL_NED": Autopilot._on_setpoint,
    "SET_POSITION_TARGET_GLOBAL_INT": Autopilot._on_setpoint,
    "SET_ATTITUDE_TARGET": Autopilot._on_setpoint,
    "SET_ACTUATOR_CONTROL_TARGET": Autopilot._on_setpoint,
    "RC_CHANNELS_OVERRIDE": Autopilot._on_rc_override,
    "FILE_TRANSFER_PROTOCOL": Autopilot._on_ftp,
}
