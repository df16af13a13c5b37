"""Work orders (companion.coop.work): written, read back, bad files named in one line."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.coop.gate import HeadlandGate, OpenGate
from companion.coop.work import WorkOrder, WorkOrderError, read_work_order, write_work_order


def test_round_trip(tmp_path: Path) -> None:
    order = WorkOrder("copter", ((0, 3), (0, 4)), ("start", "end"))
    path = tmp_path / "copter.json"
    write_work_order(order, path)
    assert read_work_order(path) == order
    assert [p.name for p in tmp_path.iterdir()] == ["copter.json"]


@pytest.mark.parametrize("text, message", [
    ("{", "work.json:1: not JSON"),
    ('{"schema": "x"}', "not a work order"),
    ('{"schema": "companion.work/1", "vehicle": "rover", "lanes": [{"parcel": 0}]}',
     "lanes[0] must be"),
    ('{"schema": "companion.work/1", "vehicle": "tractor", "lanes": '
     '[{"parcel": 0, "lane": 1, "entry": "start"}]}', "vehicle must be one of"),
    ('{"schema": "companion.work/1", "vehicle": "rover", "lanes": '
     '[{"parcel": 0, "lane": 1, "entry": "middle"}]}', "entry side must be"),
    ('{"schema": "companion.work/1", "vehicle": "rover", "lanes": []}', "one or more lanes"),
])
def test_bad_files_one_line(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "work.json"
    path.write_text(text)
    with pytest.raises(WorkOrderError) as err:
        read_work_order(path)
    assert message in str(err.value) and "\n" not in str(err.value)
    assert str(path) in str(err.value)


def test_open_gate_grants_everything() -> None:
    gate: HeadlandGate = OpenGate()
    gate.request((0, "end"))
    assert gate.granted((0, "end")) and gate.granted((1, "start"))
