"""The rover publishes its per-wheel slip, the plant's own figure, as NAMED_VALUE_FLOAT
(SLIP_FL..SLIP_RR the longitudinal slip ratio, SLIPA_FL..SLIPA_RR the slip angle) at 10 Hz,
so that slip is judged from the recorded .tlog: read back with pymavlink, equal wheel speeds in
a turn slip, wheel speeds on the ICR hardly do."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from test_autopilot_offboard import actuators
from test_autopilot_support import arm, make, send, set_mode

from conftest import bound_port
from mission_io.link import LinkSettings, open_link
from mission_io.rover4ws import Rover4wsCommand
from sitl.autopilot import Autopilot, AutopilotSettings, Flavour, VehicleKind, run_autopilot
from sitl.clock import ClockSettings
from sitl.plants.rover4ws import Rover4wsParams, icr_wheel_speeds

WHEELS = ("FL", "FR", "RL", "RR")
STEER_RAD = math.radians(20.0)
SPEED_M_S = 1.2


def wheel_speeds(on_the_icr: bool) -> tuple[float, ...]:
    p = Rover4wsParams()
    if on_the_icr:
        return icr_wheel_speeds(SPEED_M_S, STEER_RAD, -STEER_RAD, p)
    return (SPEED_M_S / p.wheel_radius_m,) * 4


async def drive_and_record(tlog: Path) -> None:
    """10 s of a tight counter-phase turn (right) on equal wheel speeds, then 10 s on the ICR
    wheel speeds, in lockstep, recorded."""
    ap = Autopilot(AutopilotSettings(vehicle=VehicleKind.ROVER4WS, flavour=Flavour.ARDUPILOT,
                                     clock=ClockSettings(mode="lockstep")))
    async with open_link("udpin:127.0.0.1:0",
                         LinkSettings(system_id=255, component_id=190)) as link:
        count = 0

        def on_odometry(msg: Any) -> None:
            nonlocal count
            count += 1
            if count == 3:
                link.send(mavlink.MAVLink_command_long_message(1, 1, 176, 0, 1, 15, 0, 0, 0, 0,
                                                               0))  # GUIDED
            if count == 5:
                link.send(mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0,
                                                               0))  # arm
            speeds = wheel_speeds(on_the_icr=msg.time_usec >= 10_000_000)
            controls = Rover4wsCommand(STEER_RAD, -STEER_RAD, *speeds).to_controls()
            link.send(mavlink.MAVLink_set_actuator_control_target_message(
                msg.time_usec, 0, 1, 1, controls))

        with link.listen(["ODOMETRY"], on_odometry):
            async with asyncio.timeout(120):
                await run_autopilot(ap, f"udpout:127.0.0.1:{bound_port(link)}",
                                    tlog_path=str(tlog),
                                    until=lambda a: a.clock.time_s >= 20.0)


def read_slip(tlog: Path) -> dict[str, np.ndarray]:
    """name -> rows (time s, value), as pymavlink reads them out of the .tlog."""
    log = mavutil.mavlink_connection(str(tlog))
    rows: dict[str, list[tuple[float, float]]] = {}
    while (msg := log.recv_match(type="NAMED_VALUE_FLOAT")) is not None:
        rows.setdefault(msg.name, []).append((msg.time_boot_ms / 1000.0, msg.value))
    return {name: np.array(values) for name, values in rows.items()}


def test_slip_is_judged_from_the_recorded_tlog(tmp_path: Path) -> None:
    tlog = tmp_path / "rover.tlog"
    asyncio.run(drive_and_record(tlog))
    slip = read_slip(tlog)
    assert sorted(slip) == sorted([f"SLIP_{w}" for w in WHEELS] + [f"SLIPA_{w}" for w in WHEELS])
    for rows in slip.values():
        assert 195 <= len(rows) <= 202  # 10 Hz of simulated time for 20 s
        assert np.allclose(np.diff(rows[1:, 0]), 0.1)
    equal = {w: slip[f"SLIP_{w}"][(slip[f"SLIP_{w}"][:, 0] > 5.0)
                                  & (slip[f"SLIP_{w}"][:, 0] < 10.0), 1] for w in WHEELS}
    icr = {w: slip[f"SLIP_{w}"][slip[f"SLIP_{w}"][:, 0] > 15.0, 1] for w in WHEELS}
    # turning right on equal wheel speeds: the inner (right) wheels spin faster than they
    # travel (driving slip > 0), the outer ones are held back (< 0)
    assert min(equal["FR"].min(), equal["RR"].min()) > 0.15
    assert max(equal["FL"].max(), equal["RL"].max()) < -0.02
    # on the ICR the wheels roll: slip far below equal wheel speeds'
    worst_icr = max(np.abs(v).max() for v in icr.values())
    worst_equal = max(np.abs(v).max() for v in equal.values())
    print(f"|slip ratio| equal speeds {worst_equal:.3f}, on the ICR {worst_icr:.4f}")
    assert worst_icr < 0.02 and worst_icr < worst_equal / 10.0


def test_the_values_are_the_plants_own() -> None:
    ap = make(VehicleKind.ROVER4WS, Flavour.ARDUPILOT)
    set_mode(ap, "GUIDED")
    arm(ap)
    checked = 0
    for _ in range(300):
        send(ap, actuators(ap, Rover4wsCommand(STEER_RAD, 0.0,
                                               *wheel_speeds(False)).to_controls()))
        values = {m.name: m.value for m in ap.step() if m.get_type() == "NAMED_VALUE_FLOAT"}
        if values:
            slip = ap.vehicle.plant.slip(ap.vehicle.x)
            for w, ratio, angle in zip(WHEELS, slip.ratio, slip.angle_rad, strict=True):
                assert values[f"SLIP_{w}"] == ratio
                assert values[f"SLIPA_{w}"] == angle
            checked += 1
    assert checked == 31  # at boot, then 10 Hz for 3 s
    # other vehicles publish none unless asked, and a stream rate can be set as any other's
    plane = make(VehicleKind.PLANE, Flavour.ARDUPILOT, null=True)
    assert not [m for _ in range(100) for m in plane.step()
                if m.get_type() == "NAMED_VALUE_FLOAT"]
    assert ap.streams.interval_us(mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT) == 100_000
