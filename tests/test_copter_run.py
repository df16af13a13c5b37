"""`companion run --vehicle copter --map DIR`: bad input is one line and exit 2, before
anything is connected (the flights themselves: tests/test_copter_loop.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
from planning_maps import map_dir

from companion.cli import main


def run_main(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    try:
        status = main(argv)
    except SystemExit as exc:  # argparse
        status = int(exc.code or 0)
    return status, capsys.readouterr().err


@pytest.mark.parametrize(("extra", "says"), [
    (["--map", "/nonexistent"], "--map /nonexistent: not a directory"),
    (["--map", "MAP", "--route", "R"], "--route R: a planned route folder is not built for "
                                       "the copter yet"),
    (["--map", "MAP", "--lanes", "0"], "--lanes must be >= 1, not 0"),
    (["--map", "MAP", "--return-agl-m", "-1"], "--return-agl-m must be a number > 0"),
    (["--map", "MAP", "--controller", "pid"], "--controller pid: the copter's map job flies "
                                              "the linear MPC ('mpc')"),
    (["--map", "MAP", "--out", "FILE"], "exists and is not a directory"),
])
def test_bad_input_is_one_line_and_exit_2(extra: list[str], says: str, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "file").write_text("x")
    argv = [{"MAP": str(map_dir("angle_37")), "FILE": str(tmp_path / "file")}.get(a, a)
            for a in extra]
    status, err = run_main(["run", "--vehicle", "copter", "--connect", "udpin:127.0.0.1:0",
                            *argv], capsys)
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and says in lines[0]
    assert "Traceback" not in err


def test_a_folder_that_is_not_a_map_is_exit_2_naming_the_file(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "map").mkdir()
    status, err = run_main(["run", "--vehicle", "copter", "--connect", "udpin:127.0.0.1:0",
                            "--map", str(tmp_path / "map")], capsys)
    assert status == 2
    assert err.strip() == (f"companion run: --map: {tmp_path / 'map' / 'occupancy.npy'}: "
                           "missing from the map folder")
