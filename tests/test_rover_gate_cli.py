"""`companion run --vehicle rover4ws --work FILE [--headlands HOST:PORT]`: bad input is one line
and exit 2, checked before anything connects."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from field_support import small_block

from companion.cli import main as companion_main
from companion.coop.work import WorkOrder, write_work_order


def rover(tmp_path: Path, *args: str) -> list[str]:
    return ["run", "--vehicle", "rover4ws", "--connect", "udpin:127.0.0.1:0", "--map",
            str(small_block()), "--out", str(tmp_path / "out"), *args]


@pytest.fixture
def work(tmp_path: Path) -> Path:
    path = tmp_path / "rover.json"
    write_work_order(WorkOrder("rover", ((0, 0), (0, 1)), ("start", "end")), path)
    return path


@pytest.mark.parametrize(("extra", "message"), [
    (("--headlands", "127.0.0.1:5000"), "--headlands gates a work order's lanes: give --work"),
    (("--work", "WORK", "--lanes", "1"), "--lanes: with --work the rover drives the work"),
    (("--work", "WORK", "--headlands", "nowhere"), "--headlands: expected HOST:PORT"),
    (("--work", "WORK", "--headlands", "127.0.0.1:0"), "--headlands: port 0 is not 1..65535"),
    (("--work", "MISSING"), "cannot read"),
    (("--work", "COPTER"), "a work order for the copter, not the rover"),
    (("--work", "UNKNOWN"), "lane 9 of parcel 0 is not a lane of --map"),
    (("--work", "BAD"), "not a work order"),
])
def test_bad_work_input_is_one_line_and_exit_2(tmp_path: Path, work: Path,
                                               capsys: pytest.CaptureFixture[str],
                                               extra: tuple[str, ...], message: str) -> None:
    copter = tmp_path / "copter.json"
    write_work_order(WorkOrder("copter", ((0, 1),), ("start",)), copter)
    unknown = tmp_path / "unknown.json"
    write_work_order(WorkOrder("rover", ((0, 9),), ("start",)), unknown)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"schema": "something/else"}))
    files = {"WORK": work, "COPTER": copter, "UNKNOWN": unknown, "BAD": bad,
             "MISSING": tmp_path / "missing.json"}
    argv = rover(tmp_path, *(str(files.get(a, a)) for a in extra))
    assert companion_main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert "Traceback" not in err[0]

