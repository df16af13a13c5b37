"""A standalone vehicle-side mission server (`mission-io serve`): heartbeats as an autopilot
(sysid 1, component 1 by default) and answers the mission protocol and the few commands a
ground station sends on connecting, so tools and ground stations can be tried without a
simulator. It does not fly anything."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_io.link import Endpoint, Heartbeat, Link, LinkSettings, open_link
from mission_io.mission import MissionItem, MissionType
from mission_io.protocol.command import CommandServer
from mission_io.protocol.common import Message, ProtocolTiming
from mission_io.protocol.drivers import serve_missions
from mission_io.protocol.server import MissionServer, ServerSettings

# AUTOPILOT_VERSION capabilities (common.xml MAV_PROTOCOL_CAPABILITY): what this server does.
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)

AUTOPILOTS = {"ardupilot": mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, "px4": mavlink.MAV_AUTOPILOT_PX4}


@dataclass(frozen=True, slots=True)
class StandaloneSettings:
    system_id: int = 1
    component_id: int = 1
    autopilot: str = "ardupilot"
    vehicle_type: int = mavlink.MAV_TYPE_FIXED_WING
    capacity: int = 1000
    timing: ProtocolTiming = ProtocolTiming()
    home_lat_deg: float = 44.6153
    home_lon_deg: float = 7.9253
    home_alt_m: float = 280.0

    def __post_init__(self) -> None:
        if self.autopilot not in AUTOPILOTS:
            raise ValueError(
                f"autopilot must be one of {sorted(AUTOPILOTS)}, not {self.autopilot!r}")
        for name in ("system_id", "component_id"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 255:
                raise ValueError(f"{name} must be an integer in 1..255, got {value!r}")
        # MISSION_COUNT.count is a uint16 (common.xml)
        if isinstance(self.capacity, bool) or not isinstance(self.capacity, int) or not (
                0 <= self.capacity <= 0xFFFF):
            raise ValueError(f"capacity must be an integer in 0..65535, got {self.capacity!r}")


def vehicle_commands(settings: StandaloneSettings) -> CommandServer:
    """What MAVSDK asks on connecting (docs/peers.md): AUTOPILOT_VERSION and HOME_POSITION."""
    commands = CommandServer()
    commands.provide_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, lambda: autopilot_version(
        settings.system_id))
    commands.provide_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION, lambda: home_position(
        settings.home_lat_deg, settings.home_lon_deg, settings.home_alt_m))
    return commands


def autopilot_version(uid: int) -> Message:
    return mavlink.MAVLink_autopilot_version_message(
        CAPABILITIES, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid)


def home_position(lat_deg: float, lon_deg: float, alt_m: float) -> Message:
    return mavlink.MAVLink_home_position_message(
        round(lat_deg * 1e7), round(lon_deg * 1e7), round(alt_m * 1000), 0.0, 0.0, 0.0,
        [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)


async def serve(url: str | Endpoint, settings: StandaloneSettings = StandaloneSettings(),
                on_ready: Callable[[Link, MissionServer], None] | None = None,
                on_change: Callable[[MissionType, tuple[MissionItem, ...]], None] | None = None
                ) -> None:
    """Run until cancelled."""
    link_settings = LinkSettings(
        system_id=settings.system_id, component_id=settings.component_id,
        heartbeat=Heartbeat(mav_type=settings.vehicle_type,
                            autopilot=AUTOPILOTS[settings.autopilot],
                            system_status=mavlink.MAV_STATE_STANDBY))
    server = MissionServer(ServerSettings(settings.capacity, settings.timing),
                           on_change=on_change)
    async with open_link(url, link_settings) as link:
        if on_ready is not None:
            on_ready(link, server)
        await serve_missions(link, server, vehicle_commands(settings))


def run_forever(url: str | Endpoint, settings: StandaloneSettings) -> None:
    asyncio.run(serve(url, settings))
