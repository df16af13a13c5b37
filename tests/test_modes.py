"""mission_io.modes: the autopilots' mode numbers by name and back, DO_SET_MODE's params as
MAVSDK sends them, and the SITL numbering its modes from the same tables."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_io.modes import (
    Flavour,
    ModeError,
    VehicleKind,
    mode_table,
    px4_custom_mode,
    set_mode_params,
)
from sitl.autopilot import modes as sitl_modes


@pytest.mark.parametrize(("flavour", "vehicle", "name", "number"), [
    (Flavour.ARDUPILOT, VehicleKind.COPTER, "GUIDED", 4),
    (Flavour.ARDUPILOT, VehicleKind.COPTER, "BRAKE", 17),
    (Flavour.ARDUPILOT, VehicleKind.PLANE, "GUIDED", 15),
    (Flavour.ARDUPILOT, VehicleKind.PLANE, "FBWA", 5),
    (Flavour.ARDUPILOT, VehicleKind.ROVER4WS, "HOLD", 4),
    (Flavour.PX4, VehicleKind.COPTER, "OFFBOARD", 6 << 16),
    (Flavour.PX4, VehicleKind.PLANE, "AUTO.LOITER", 4 << 16 | 3 << 24),
    (Flavour.PX4, VehicleKind.ROVER4WS, "AUTO.MISSION", 4 << 16 | 4 << 24),
])
def test_the_autopilots_own_numbers(flavour: Flavour, vehicle: VehicleKind, name: str,
                                    number: int) -> None:
    table = mode_table(flavour, vehicle)
    assert table.number(name) == number
    assert table.number(name.lower()) == number  # names are case-insensitive
    assert table.name(number) == name


@pytest.mark.parametrize("flavour", list(Flavour))
@pytest.mark.parametrize("vehicle", list(VehicleKind))
def test_names_and_numbers_go_both_ways(flavour: Flavour, vehicle: VehicleKind) -> None:
    table = mode_table(flavour, vehicle)
    for name in table.names:
        assert table.name(table.number(name)) == name
    assert table.name(12345) is None and table.describe(12345) == "mode 12345"
    with pytest.raises(ModeError, match="has no mode 'NOPE'"):
        table.number("NOPE")


@pytest.mark.parametrize("flavour", list(Flavour))
@pytest.mark.parametrize("vehicle", list(VehicleKind))
def test_the_sitl_numbers_its_modes_from_the_shared_tables(flavour: Flavour,
                                                          vehicle: VehicleKind) -> None:
    shared = mode_table(flavour, vehicle)
    sitl = sitl_modes.mode_table(flavour, vehicle)
    assert sitl.entries
    for entry in sitl.entries:
        assert shared.number(entry.name) == entry.custom_mode
    assert sitl_modes.Flavour is Flavour and sitl_modes.VehicleKind is VehicleKind


def test_set_mode_params_as_mavsdk_sends_them() -> None:
    # docs/peers.md: PX4 OFFBOARD 129,6,0 (armed), AUTO.LOITER 129,4,3; ArduCopter GUIDED 129,4
    px4 = mode_table(Flavour.PX4, VehicleKind.COPTER)
    assert set_mode_params(Flavour.PX4, px4.number("OFFBOARD"), armed=True) == (129, 6, 0)
    assert set_mode_params(Flavour.PX4, px4.number("AUTO.LOITER"), armed=True) == (129, 4, 3)
    assert set_mode_params(Flavour.PX4, px4.number("POSCTL")) == (1, 3, 0)
    assert set_mode_params(Flavour.ARDUPILOT, 4, armed=True) == (129, 4, 0)
    assert set_mode_params(Flavour.ARDUPILOT, 0) == (1, 0, 0)
    with pytest.raises(ModeError, match="not a PX4 custom mode"):
        set_mode_params(Flavour.PX4, 4)  # an ArduPilot number
    assert px4_custom_mode(4, 3) == 0x03040000


def test_flavour_and_kind_from_the_heartbeat() -> None:
    assert Flavour.from_autopilot(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA) is Flavour.ARDUPILOT
    assert Flavour.from_autopilot(mavlink.MAV_AUTOPILOT_PX4) is Flavour.PX4
    assert Flavour.from_autopilot(mavlink.MAV_AUTOPILOT_INVALID) is None
    assert VehicleKind.from_mav_type(mavlink.MAV_TYPE_HEXAROTOR) is VehicleKind.COPTER
    assert VehicleKind.from_mav_type(mavlink.MAV_TYPE_FIXED_WING) is VehicleKind.PLANE
    assert VehicleKind.from_mav_type(mavlink.MAV_TYPE_GROUND_ROVER) is VehicleKind.ROVER4WS
    assert VehicleKind.from_mav_type(mavlink.MAV_TYPE_GCS) is None
    for kind in VehicleKind:
        assert VehicleKind.from_mav_type(kind.mav_type) is kind
