"""The in-field work split (companion.planning.cooperative) and the headland co-occupancy check
on tracks (companion.planning.cooccupancy), on hand-built lanes, headlands and tracks, and the
split on the synthetic Parcel F map."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pyproj import CRS
from shapely.geometry import box

from companion.planning.clearance import ClearanceField
from companion.planning.cooccupancy import (
    Track,
    TrackError,
    co_occupancy,
    report,
    track_from_tlog,
)
from companion.planning.cooperative import (
    CooperativePlan,
    Headland,
    LaneWork,
    Segment,
    SplitSettings,
    VehicleWork,
    schedule,
    split_work,
    starts_from,
)
from companion.planning.mapdata import DEFAULT_VALUES, ObstacleReading, VineyardMap
from mission_io.geo import LocalFrame

LENGTH_M = 50.0
SPACING_M = 2.5
#: the two headlands of parcel 0: beyond x = 0 (start) and x = 50 (end); each lane's line runs
#: 3 m into each
HEADLANDS = (Headland(0, "start", box(-12.0, -5.0, 3.0, 40.0)),
             Headland(0, "end", box(47.0, -5.0, 62.0, 40.0)))


def lane(i: int, rover_fits: bool = True) -> LaneWork:
    y = i * SPACING_M
    return LaneWork(0, i, np.array([[0.0, y], [LENGTH_M / 2, y], [LENGTH_M, y]]), rover_fits,
                    {"start": 3.0, "end": 3.0}, "" if rover_fits else "too narrow")


def overlaps(segments: tuple[Segment, ...] | list[Segment], gap_s: float = 0.0
             ) -> list[tuple[Segment, Segment]]:
    """Pairs of the two vehicles' pieces in one headland closer than `gap_s` in time."""
    held = [s for s in segments if s.headland is not None and s.kind != "wait"]
    return [(a, b) for a, b in itertools.combinations(held, 2)
            if a.vehicle != b.vehicle and a.headland == b.headland
            and min(a.end_s, b.end_s) + gap_s > max(a.start_s, b.start_s) + 1e-9]


def test_a_conflict_is_removed_by_a_wait_that_says_where_and_for_whom() -> None:
    lanes = {ln.key: ln for ln in (lane(0), lane(4))}
    s = SplitSettings(gap_s=2.0)
    works = {"rover": VehicleWork("rover", ((0, 0),), ("start",)),
             "copter": VehicleWork("copter", ((0, 4),), ("start",))}
    # both would enter the start headland at t = 0
    unscheduled = schedule(works, lanes, SplitSettings(gap_s=0.0))
    naive = [s for s in unscheduled if s.kind != "wait"]
    shifted = [Segment(x.vehicle, x.kind, 0.0, x.end_s - x.start_s, x.headland, x.lane)
               for x in naive if x.kind == "enter"]
    assert overlaps(shifted)  # the conflict is real
    segments = schedule(works, lanes, s)
    assert overlaps(segments, s.gap_s) == []
    (wait,) = [x for x in segments if x.kind == "wait"]
    assert wait.vehicle == "copter" and wait.start_s == 0.0
    rover_enter = next(x for x in segments if x.vehicle == "rover" and x.kind == "enter")
    assert wait.end_s == pytest.approx(rover_enter.end_s + s.gap_s)
    assert "before entering the field" in wait.note and "taken by the rover" in wait.note


def test_a_turn_conflict_makes_one_vehicle_wait_in_its_lane() -> None:
    lanes = {ln.key: ln for ln in (lane(0), lane(1), lane(6), lane(7))}
    # the same speeds for both, so their turns at the end headland would coincide
    s = SplitSettings(gap_s=1.0)
    works = {"rover": VehicleWork("rover", ((0, 0), (0, 1)), ("start", "end")),
             "copter": VehicleWork("copter", ((0, 6), (0, 7)), ("end", "start"))}
    segments = schedule(works, lanes, s)
    assert overlaps(segments, s.gap_s) == []
    # the copter enters at the end headland, the rover turns there later: whoever asks later
    # waits, stopped in its lane short of the headland or before entering
    waits = [x for x in segments if x.kind == "wait"]
    assert all("headland" in w.note for w in waits)
    for v in ("rover", "copter"):
        mine = [x for x in segments if x.vehicle == v]
        assert all(a.end_s == pytest.approx(b.start_s) for a, b in itertools.pairwise(mine))


def test_the_quadrotor_takes_what_the_rover_cannot_and_every_lane_is_worked_once() -> None:
    lanes = [lane(i, rover_fits=i != 2) for i in range(6)]
    plan = split_work(lanes)
    rover, copter = plan.work["rover"].lanes, plan.work["copter"].lanes
    assert (0, 2) in copter and (0, 2) not in rover
    assert sorted(rover + copter) == [ln.key for ln in lanes]
    assert overlaps(plan.segments, SplitSettings().gap_s) == []
    assert "does not fit" in plan.rule and plan.candidates == (5 + 1) * 2 * 4


def test_the_split_balances_the_two_and_no_other_cut_finishes_earlier() -> None:
    lanes = [lane(i) for i in range(8)]
    plan = split_work(lanes)
    rover, copter = plan.work["rover"].lanes, plan.work["copter"].lanes
    # the quadrotor flies 3 m/s, the rover drives 1.2 m/s: it takes more lanes, not all
    assert 0 < len(rover) < len(copter)
    assert overlaps(plan.segments, SplitSettings().gap_s) == []
    keys = [ln.key for ln in lanes]
    by_key = {ln.key: ln for ln in lanes}
    for k in range(len(keys) + 1):  # every rover-first cut, its own orders, as split_work
        alone = {"rover": VehicleWork("rover", tuple(keys[:k]),
                                      tuple(["start", "end"] * 4)[:k]),
                 "copter": VehicleWork("copter", tuple(keys[k:]),
                                       tuple(["end", "start"] * 4)[:len(keys) - k])}
        other = max(seg.end_s for seg in schedule(alone, by_key, SplitSettings()))
        assert plan.makespan_s <= other + 1e-6


@pytest.mark.parametrize("rover_xy, copter_xy", [((-5.0, 0.0), (55.0, 17.5)),
                                                  ((55.0, 17.5), (-5.0, 0.0))])
def test_each_vehicle_starts_in_the_headland_and_at_the_edge_it_stands_at(
        rover_xy: tuple[float, float], copter_xy: tuple[float, float]) -> None:
    """A vehicle put down in one headland enters its first lane there, and the rover takes
    the edge it stands at: neither crosses the parcel (the quadrotor: the canopy) to begin."""
    lanes = [lane(i) for i in range(8)]
    starts = starts_from(HEADLANDS, lanes, {"rover": np.array(rover_xy),
                                            "copter": np.array(copter_xy)})
    plan = split_work(lanes, starts=starts)
    side = {v: "start" if xy[0] < 0 else "end" for v, xy in
            (("rover", rover_xy), ("copter", copter_xy))}
    for v in ("rover", "copter"):
        assert plan.work[v].entry_sides[0] == side[v]
    rover_lanes = {k[1] for k in plan.work["rover"].lanes}
    assert (0 in rover_lanes) == (rover_xy[1] == 0.0)
    assert overlaps(plan.segments, SplitSettings().gap_s) == []
    assert plan.candidates == (8 + 1) * 1 * 1


def test_random_layouts_never_share_a_headland_in_the_plan() -> None:
    rng = np.random.default_rng(3)
    for _ in range(15):
        n = int(rng.integers(2, 9))
        lanes = [LaneWork(0, i, np.array([[0.0, i * 2.5], [float(rng.uniform(20, 80)),
                                                            i * 2.5]]),
                          bool(rng.random() > 0.2), {"start": float(rng.uniform(1, 4)),
                                                     "end": float(rng.uniform(1, 4))})
                 for i in range(n)]
        gap_s = float(rng.uniform(0, 3))
        plan: CooperativePlan = split_work(lanes, SplitSettings(gap_s=gap_s))
        assert overlaps(plan.segments, gap_s - 1e-9) == []
        assert sorted(plan.work["rover"].lanes + plan.work["copter"].lanes) == \
            [ln.key for ln in lanes]


# ------------------------------------------------------------------------ the checker


def track(name: str, pieces: list[tuple[float, float, float, float]]) -> Track:
    """Straight pieces (t0, x0, t1, x1) along y = 0, sampled at 10 Hz."""
    t, x = [], []
    for t0, x0, t1, x1 in pieces:
        ts = np.arange(t0, t1, 0.1)
        t.append(ts)
        x.append(x0 + (x1 - x0) * (ts - t0) / (t1 - t0))
    tt, xx = np.concatenate(t), np.concatenate(x)
    return Track(name, tt, xx, np.zeros_like(xx))


def test_the_checker_finds_a_planted_conflict_and_none_in_a_clean_pair() -> None:
    # the rover: start headland 0-10 s, the lane 10-50 s, in the end headland 50-60 s
    rover = track("rover", [(0, -5, 10, 5), (10, 5, 50, 45), (50, 45, 60, 55)])
    # planted: the copter comes into the end headland at 55 s, while the rover is there
    copter = track("copter", [(40, 30, 55, 46.9), (55, 47.5, 70, 55)])
    (found,) = co_occupancy(rover, copter, HEADLANDS)
    assert found.headland == (0, "end")
    assert found.start_s == pytest.approx(55.0, abs=0.11)
    assert found.end_s == pytest.approx(60.0, abs=0.11)
    clean = track("copter", [(40, 30, 62, 46.9), (62, 47.5, 70, 55)])
    assert co_occupancy(rover, clean, HEADLANDS) == []
    info = report(rover, clean, HEADLANDS)
    assert info["pass"] and info["count"] == 0 and info["common_time_s"] > 10


def test_the_margin_counts_a_vehicle_beside_the_headland() -> None:
    rover = track("rover", [(0, 46.0, 20, 50.0)])  # ends inside the end headland (x > 47)
    copter = track("copter", [(0, 46.5, 20, 46.5)])  # hovers 0.5 m short of it
    assert co_occupancy(rover, copter, HEADLANDS) == []
    assert [c.headland for c in co_occupancy(rover, copter, HEADLANDS, margin_m=1.0)] == \
        [(0, "end")]


def test_tracks_whose_times_go_back_are_refused() -> None:
    with pytest.raises(TrackError, match="never go back"):
        Track("bad", np.array([0.0, 2.0, 1.0]), np.zeros(3), np.zeros(3))


UTM32 = CRS.from_epsg(32632)
ORIGIN_EN = (400_000.0, 4_940_000.0)


def tiny_map() -> VineyardMap:
    """A map whose local frame is UTM 32N minus ORIGIN_EN (only its frame is used)."""
    blocked = np.zeros((4, 4), bool)
    return VineyardMap("mem", UTM32, ORIGIN_EN, np.zeros((4, 4), np.uint8), 1.0, (), (),
                       blocked, ClearanceField(blocked, 1.0), ObstacleReading(),
                       dict(DEFAULT_VALUES))


def write_tlog(path: Path, sysid: int, messages: list[tuple[float, object]]) -> None:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    with open(path, "wb") as f:
        for stamp, msg in messages:
            f.write(int(stamp * 1e6).to_bytes(8, "big"))
            f.write(msg.pack(mav))  # type: ignore[attr-defined]


def test_tracks_are_read_from_tlogs_in_global_and_local_positions(tmp_path: Path) -> None:
    m = tiny_map()
    # two vehicles at local x = 50 + t, y = 0 (end headland from 47 m), one sent as GLOBAL,
    # the other as LOCAL_POSITION_NED about its origin; both stamped on the shared time
    lon, lat = m.to_lonlat(np.array([0.0]), np.array([0.0]))
    frame = LocalFrame(float(lat[0]), float(lon[0]), 200.0)
    glob, local = [], []
    for k in range(0, 100):
        t = k * 0.1
        xs, ys = m.to_lonlat(np.array([40.0 + t]), np.array([0.0]))
        glob.append((1000 + t, mavlink.MAVLink_global_position_int_message(
            int(t * 1000), round(float(ys[0]) * 1e7), round(float(xs[0]) * 1e7),
            0, 0, 0, 0, 0, 0)))
        north, east = frame.from_geodetic(float(ys[0]), float(xs[0]))
        local.append((2000 + t, mavlink.MAVLink_local_position_ned_message(
            int(t * 1000), north, east, 0, 0, 0, 0)))
    write_tlog(tmp_path / "rover.tlog", 2, glob)
    write_tlog(tmp_path / "copter.tlog", 3, [
        (1999.0, mavlink.MAVLink_gps_global_origin_message(
            round(float(lat[0]) * 1e7), round(float(lon[0]) * 1e7), 200_000, 0)),
        *local])
    rover = track_from_tlog(tmp_path / "rover.tlog", m)
    copter = track_from_tlog(tmp_path / "copter.tlog", m, message="LOCAL_POSITION_NED",
                             sysid=3)
    assert rover.t_s[-1] == pytest.approx(9.9) and copter.t_s[-1] == pytest.approx(9.9)
    assert np.allclose(rover.x_m, copter.x_m, atol=0.05)
    assert np.allclose(rover.x_m, 40.0 + rover.t_s, atol=0.05)
    (found,) = co_occupancy(rover, copter, HEADLANDS)
    assert found.headland == (0, "end") and found.start_s == pytest.approx(7.0, abs=0.11)
    # the tlog's own stamps are another clock: 1000 s apart here, so nothing is shared
    late = track_from_tlog(tmp_path / "copter.tlog", m, message="LOCAL_POSITION_NED",
                           clock="tlog")
    early = track_from_tlog(tmp_path / "rover.tlog", m, clock="tlog")
    assert co_occupancy(early, late, HEADLANDS) == []
    write_tlog(tmp_path / "no-origin.tlog", 3, local)
    with pytest.raises(TrackError, match="needs its GPS_GLOBAL_ORIGIN or HOME_POSITION"):
        track_from_tlog(tmp_path / "no-origin.tlog", m, message="LOCAL_POSITION_NED")
    with pytest.raises(TrackError, match="no GLOBAL_POSITION_INT from system 7"):
        track_from_tlog(tmp_path / "rover.tlog", m, sysid=7)


def test_the_parcel_f_map_is_split_with_every_lane_once() -> None:
    from planning_maps import map_dir

    from companion.planning.cooperative import plan_cooperative, read_headlands
    from companion.planning.mapdata import load_map

    m = load_map(map_dir("parcel_f"))
    headlands = read_headlands(m)
    assert {h.side for h in headlands} == {"start", "end"}
    plan = plan_cooperative(m)
    worked = plan.work["rover"].lanes + plan.work["copter"].lanes
    assert sorted(worked) == sorted((ln.parcel, ln.lane) for ln in m.lanes)
    assert plan.work["rover"].lanes and plan.work["copter"].lanes
    assert overlaps(plan.segments, SplitSettings().gap_s) == []
    info = plan.to_dict()
    assert info["makespan_s"] > 0 and len(info["segments"]) >= 2 * len(worked)
