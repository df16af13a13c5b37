"""Mission Planner / QGroundControl "QGC WPL 110" files (.waypoints, .txt, .mission).

The format (docs/peers.md, "The .waypoints (QGC WPL 110) format as the anchors read it"): a header
line ``QGC WPL 110``, then one item per line with 12 fields,
``seq current frame command param1 param2 param3 param4 x y z autocontinue``.

Reading accepts what pymavlink's ``MAVWPLoader._read_waypoints_v110`` accepts (any whitespace
between fields, CRLF, blank lines, ``#`` comment lines, the file's seq ignored and renumbered, a
Mission Planner home row with command 0 turned into NAV_WAYPOINT) and agrees with it item for
item, except that the home row of a Mission Planner fence or rally file is not made a fence or
rally item (`list_layout`). It is stricter where pymavlink would raise a bare ValueError or
silently misread: numbers must be plain ASCII decimals, and a locale comma decimal is named as
such. Every error is a one-line MissionFileError naming the file and the 1-based line.

Home: row 0 of a mission is its home when it is a NAV_WAYPOINT; any other command there is
kept as the first mission item, with a warning (`list_layout`).

Writing follows Mission Planner: tab-separated, home at row 0, 8 decimals where that is exact;
any value 8 decimals would round is written with repr(), so read -> write -> read is lossless.
Fence and rally lists are written so that Mission Planner and MAVProxy both read them
(`format_waypoints`).
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass

from mission_io.atomic import read_bytes, write_text_atomic
from mission_io.errors import MissionFileError, MissionValidationError
from mission_io.mission import (
    CMD_NAV_WAYPOINT,
    Mission,
    MissionItem,
    MissionType,
    command_name,
    infer_mission_type,
)

__all__ = [
    "WPL_HEADER",
    "WaypointsFile",
    "decode_text",
    "format_waypoints",
    "list_layout",
    "parse_waypoints",
    "parse_waypoints_file",
    "read_waypoints",
    "read_waypoints_file",
    "write_waypoints",
]

WPL_HEADER = "QGC WPL 110"

_FIELDS = ("seq", "current", "frame", "command", "param1", "param2", "param3", "param4",
           "x (latitude)", "y (longitude)", "z (altitude)", "autocontinue")
# Integer fields and their MISSION_ITEM_INT ranges (seq, frame, command: uint16/uint8/uint16;
# current, autocontinue: uint8).
_INT_FIELDS = {0: 0xFFFF, 1: 0xFF, 2: 0xFF, 3: 0xFFFF, 11: 0xFF}
_INT_RE = re.compile(r"[+-]?[0-9]{1,20}")
# What float() accepts, minus its extras (underscores, non-ASCII digits, surrounding spaces),
# so that a number in a file means the same to every reader.
_FLOAT_RE = re.compile(
    r"[+-]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|nan|inf|infinity)",
    re.IGNORECASE,
)
_COMMA_DECIMAL_RE = re.compile(r"[+-]?[0-9]*,[0-9]+(?:[eE][+-]?[0-9]+)?")
# A whole well-formed row in one match: the fast path. Rows that do not match go field by field
# through _parse_field, which names the field that is wrong.
_INT = r"\+?[0-9]{1,5}"
_ROW_RE = re.compile(r"\s+".join(
    [f"({_INT})"] * 4 + [f"({_FLOAT_RE.pattern})"] * 7 + [f"({_INT})"]), re.IGNORECASE)


def decode_text(data: bytes, path: str) -> str:
    """Strict UTF-8 (a BOM is dropped); binary, undecodable or empty input is a MissionFileError."""
    nul = data.find(b"\x00")
    if nul >= 0:
        raise MissionFileError(path, data.count(b"\n", 0, nul) + 1,
                               "binary data (a NUL byte), not a text mission file")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise MissionFileError(path, data.count(b"\n", 0, e.start) + 1,
                               f"not UTF-8 text (byte 0x{data[e.start]:02x}; a binary file?)"
                               ) from None
    if not text.strip():
        raise MissionFileError(path, 1, "empty file")
    return text


def read_waypoints(path: str | os.PathLike[str]) -> Mission:
    name = os.fspath(path)
    return parse_waypoints(decode_text(read_bytes(name), name), name)


def _show(token: str) -> str:
    """A token for a one-line message: quoted, shortened, control characters escaped."""
    short = token if len(token) <= 40 else token[:37] + "..."
    return f"'{short}'" if short.isprintable() else repr(short)


def _parse_field(index: int, token: str, path: str, line: int) -> int | float:
    name = _FIELDS[index]
    if index in _INT_FIELDS:
        if _INT_RE.fullmatch(token):
            value = int(token)
            if not 0 <= value <= _INT_FIELDS[index]:
                raise MissionFileError(path, line, f"{name} {value} out of range "
                                       f"[0, {_INT_FIELDS[index]}]")
            return value
        kind = "an integer"
    else:
        if _FLOAT_RE.fullmatch(token):
            return float(token)
        kind = "a number"
    hint = ""
    if _COMMA_DECIMAL_RE.fullmatch(token):
        hint = " (a comma decimal? use '.')"
    elif index in _INT_FIELDS and _FLOAT_RE.fullmatch(token):
        hint = " (a whole number is required here)"
    raise MissionFileError(path, line, f"{name}: {_show(token)} is not {kind}{hint}")


@dataclass(frozen=True, slots=True)
class WaypointsFile:
    """What a QGC WPL 110 file holds: its list, the file line of each item (1-based), and the
    home row of a Mission Planner fence or rally file, which is not part of the list."""

    mission: Mission
    item_lines: tuple[int, ...]
    home: MissionItem | None = None


def parse_waypoints(text: str, path: str = "<string>") -> Mission:
    """Parse the text of a QGC WPL 110 file (see the module doc for what is accepted)."""
    return parse_waypoints_file(text, path).mission


def read_waypoints_file(path: str | os.PathLike[str]) -> WaypointsFile:
    name = os.fspath(path)
    return parse_waypoints_file(decode_text(read_bytes(name), name), name)


def parse_waypoints_file(text: str, path: str = "<string>") -> WaypointsFile:
    """`parse_waypoints`, with the items' lines and a Mission Planner fence/rally home row."""
    text = text.removeprefix("\ufeff")
    if not text.strip():
        raise MissionFileError(path, 1, "empty file")
    # Universal newlines, as pymavlink's text-mode open() sees them; line numbers count these.
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    header = lines[0].strip()
    if WPL_HEADER not in header:
        what = "unsupported format" if "QGC WPL" in header else "not a QGC WPL 110 file, header"
        raise MissionFileError(path, 1, f"{what} {_show(header)}; expected '{WPL_HEADER}'")

    rows: list[tuple[list[int], list[float]]] = []  # (seq current frame command autocontinue,
    item_lines: list[int] = []                      #  param1..4 x y z)
    for line_no, raw in enumerate(lines[1:], start=2):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        row = _ROW_RE.fullmatch(line)
        if row is not None:
            g = row.groups()
            ints = [int(g[0]), int(g[1]), int(g[2]), int(g[3]), int(g[11])]
            # the pattern admits no sign and at most 5 digits: only the upper bounds can fail
            if (ints[0] <= 0xFFFF and ints[1] <= 0xFF and ints[2] <= 0xFF and ints[3] <= 0xFFFF
                    and ints[4] <= 0xFF):
                rows.append((ints, list(map(float, g[4:11]))))
                item_lines.append(line_no)
                continue
        fields = line.split()
        if len(fields) != len(_FIELDS):
            hint = " (fields are separated by tabs or spaces, not commas)" if (
                len(fields) < len(_FIELDS) and "," in line) else ""
            raise MissionFileError(
                path, line_no, f"expected {len(_FIELDS)} fields (seq current frame command "
                f"param1..4 x y z autocontinue), found {len(fields)}{hint}")
        v = [_parse_field(i, token, path, line_no) for i, token in enumerate(fields)]
        rows.append(([int(v[i]) for i in (0, 1, 2, 3, 11)], [float(x) for x in v[4:11]]))
        item_lines.append(line_no)
    if rows and rows[0][0][3] == 0 and rows[0][0][0] == 0:
        # A Mission Planner home row (command 0); pymavlink mavwp.py does the same.
        rows[0][0][3] = CMD_NAV_WAYPOINT

    mission_type, home_row = list_layout([ints[3] for ints, _ in rows])
    home: tuple[list[int], list[float]] | None = None
    if home_row and mission_type != MissionType.MISSION:
        home = rows.pop(0)  # Mission Planner's fence / rally file: its home row, not an item
        item_lines.pop(0)

    # Seq gaps and duplicates are renumbered in file order (as pymavlink and Mission Planner
    # do); a warning marks each place the file's numbering breaks. A fence or rally list may
    # start at 1: Mission Planner numbers its items after the home row it writes first.
    warnings = []
    file_seqs = [ints[0] for ints, _ in rows]
    first_seqs = (0,) if mission_type == MissionType.MISSION else (0, 1)
    for index, (file_seq, line_no) in enumerate(zip(file_seqs, item_lines, strict=True)):
        ok = file_seq in first_seqs if index == 0 else file_seq == file_seqs[index - 1] + 1
        if not ok:
            warnings.append(f"{path}:{line_no}: seq {file_seq} renumbered to {index}")

    items = tuple(MissionItem(n, ints[2], ints[3], ints[1], ints[4], f[0], f[1], f[2], f[3],
                              f[4], f[5], f[6], mission_type)
                  for n, (ints, f) in enumerate(rows))
    if mission_type == MissionType.MISSION and items and not home_row:
        warnings.append(f"{path}:{item_lines[0]}: row 0 is {command_name(items[0].command)}, "
                        "not a NAV_WAYPOINT, so it is no home position: kept as mission item 0")
    try:
        mission = Mission(items, mission_type, home_at_seq0=home_row and
                          mission_type == MissionType.MISSION, warnings=tuple(warnings))
    except MissionValidationError as e:
        at = item_lines[e.seq] if e.seq is not None and 0 <= e.seq < len(items) else None
        raise MissionFileError(path, at, str(e)) from None
    home_item = None
    if home is not None:
        ints, f = home
        home_item = MissionItem(0, ints[2], ints[3], ints[1], ints[4], f[0], f[1], f[2], f[3],
                                f[4], f[5], f[6])
    return WaypointsFile(mission, tuple(item_lines), home_item)


def list_layout(commands: Sequence[int]) -> tuple[MissionType, bool]:
    """How a QGC WPL 110 file's rows are read, from their commands: (list type, whether row 0 is
    a home row).

    - Only fence (or only rally) commands: a fence (rally) list with no home row, as pymavlink
      tests/fence-110.txt and rally-110.txt and MAVProxy's ``fence save`` write it.
    - A NAV_WAYPOINT, then only fence (rally) commands: Mission Planner's fence (rally) file.
      Its planner saves every list as home row + items (GCSViews/FlightPlanner.cs,
      savewaypoints) and drops row 0 again when it loads a file into its FENCE or RALLY list
      (readQGC110wpfile).
    - Anything else is a mission; row 0 is its home when it is a NAV_WAYPOINT (Mission Planner
      and ArduPilot keep home there). A row 0 of another command (e.g. MAVSDK's
      mission_planner_sample.txt starts with a NAV_TAKEOFF) is no home: MAVSDK's own import
      (mission_import.cpp) keeps it as the first item, and so do we.
    """
    listed = infer_mission_type(commands)
    if listed != MissionType.MISSION:
        return listed, False
    if commands and commands[0] == CMD_NAV_WAYPOINT:
        after_home = infer_mission_type(commands[1:])
        return after_home, True
    return MissionType.MISSION, False


def _format_float(value: float) -> str:
    # Mission Planner writes 8 decimals; where that would round the value, repr() is the
    # shortest text that reads back as the same float. NaN is spelled as .NET writes and parses
    # it (Mission Planner runs on .NET); Python's float() and Qt's toDouble() read it too.
    if math.isnan(value):
        return "NaN"
    if math.isfinite(value) and abs(value) < 1e15:
        text = f"{value:.8f}"
        if float(text) == value:
            return text
    return repr(value)


def format_waypoints(mission: Mission, *, crlf: bool = False) -> str:
    """The QGC WPL 110 text of `mission`, as Mission Planner writes it (tabs, home at row 0).

    A fence or rally list is written without a home row, numbered from 1: Mission Planner
    numbers such a list after the home row it writes first, and when a file's first row is not
    seq 0 it puts a blank home before it (ExtLibs/Utilities/MissionFile.cs, ReadWaypointFile),
    which its FENCE / RALLY list then drops again; pymavlink and MAVProxy renumber from 0 and
    keep every row. So both read the same list back.

    Raises MissionValidationError for a mission the file cannot hold so that it reads back the
    same: integer fields out of range, or commands that would be read as another kind of list.
    """
    if mission.mission_type == MissionType.MISSION and not mission.home_at_seq0 and mission.items:
        # A .waypoints mission always has home at row 0 (docs/peers.md; Mission Planner, ArduPilot):
        # a mission without one (PX4 style) gets a zero home row, DO_JUMP targets shifted by one.
        mission = mission.to_ardupilot()
    if mission.items:
        read_as = list_layout([item.command for item in mission.items])
        expected = (mission.mission_type, mission.home_at_seq0)
        if read_as != expected:
            if mission.mission_type == MissionType.MISSION and read_as[0] == MissionType.MISSION:
                raise MissionValidationError(
                    0, f"a home item must be a NAV_WAYPOINT, not "
                    f"{command_name(mission.items[0].command)}")
            what = ("Mission Planner's home row and " if read_as[1] else "") + read_as[0].name
            raise MissionValidationError(
                None, f"a {mission.mission_type.name} list of these commands would read back "
                f"from a .waypoints file as {what}")
    first_seq = 0 if mission.mission_type == MissionType.MISSION else 1
    rows = [WPL_HEADER]
    for item in mission.items:
        ints = (item.seq + first_seq, item.current, item.frame, item.command, item.autocontinue)
        for index, value in zip((0, 1, 2, 3, 11), ints, strict=True):
            if not 0 <= value <= _INT_FIELDS[index]:
                raise MissionValidationError(
                    item.seq, f"{_FIELDS[index]} {value} out of range [0, {_INT_FIELDS[index]}]")
        floats = (item.param1, item.param2, item.param3, item.param4, item.x, item.y, item.z)
        rows.append("\t".join([*(str(v) for v in ints[:4]), *(_format_float(v) for v in floats),
                               str(item.autocontinue)]))
    newline = "\r\n" if crlf else "\n"
    return newline.join(rows) + newline


def write_waypoints(mission: Mission, path: str | os.PathLike[str], *,
                    crlf: bool = False) -> None:
    """Write atomically (temp file + os.replace): a failed write leaves any old file intact."""
    write_text_atomic(path, format_waypoints(mission, crlf=crlf))
