"""The simulated autopilot: a MAVLink endpoint that speaks as ArduPilot or PX4 in front of a
simulated plane, copter or 4WS rover.

- `core.Autopilot`: the sans-I/O vehicle (modes, arming, commands, missions, offboard) —
  `on_message` in, `step` forward, messages out; it composes `telemetry.Telemetry` (streams,
  rates, requestable messages, builders) and `failsafe.FailsafePolicy` (what fires and what it
  asks for);
- `endpoint.run_autopilot`: it on an asyncio `Link`, paced in real time, at a speed-up, or in
  lockstep;
- `modes`, `params`, `telemetry`, `vehicle`, `navigation`, `mission_runner`, `commands`,
  `offboard`, `failsafe`, `ftp` (MAVLink FTP, read-only), `camera` (photos by distance,
  DO_SET_CAM_TRIGG_DIST), `launch` (the plane's hand launch, planned against the terrain): the
  parts, each named for what it holds.
"""

from sitl.autopilot.core import Autopilot, AutopilotSettings, Home
from sitl.autopilot.endpoint import RunResult, run_autopilot, serve
from sitl.autopilot.modes import Behaviour, Flavour, VehicleKind, mode_table

__all__ = [
    "Autopilot",
    "AutopilotSettings",
    "Behaviour",
    "Flavour",
    "Home",
    "RunResult",
    "VehicleKind",
    "mode_table",
    "run_autopilot",
    "serve",
]
