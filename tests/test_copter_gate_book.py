"""The headland gating's reference book, open loop (`companion.jobs.copter_gate`): the sample
sequence the MPC is given, followed exactly, is the nominal one with an open gate, and with a
refusing gate a smooth stop short of the headland, a hover while refused and the nominal
again — never a jump, never inside the refused headland."""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import shapely
from planning_maps import map_dir

from companion.coop.gate import HeadlandGate, OpenGate
from companion.guidance.copter_reference import CopterReferenceSettings
from companion.jobs.copter import headland_book
from companion.jobs.copter_gate import (
    CopterGateError,
    GateCursor,
    GateSettings,
    ReferenceBook,
    build_book,
    headlands_in_frame,
    smoothstep7,
    smoothstep7_integral,
)
from companion.jobs.copter_plan import home_beside_first_lane, plan_copter_flight
from companion.planning.cooperative import HeadlandKey, read_headlands
from companion.planning.errors import MapFolderError

ORDER = [((0, 1), "start"), ((0, 0), "end")]
HORIZON = 20


@pytest.fixture(scope="module")
def book() -> ReferenceBook:
    folder = map_dir("angle_37")
    plan = plan_copter_flight(folder, home_beside_first_lane(folder, None, order=ORDER), None,
                              CopterReferenceSettings(return_height_agl_m=3.4), ORDER)
    grown = headlands_in_frame(plan.map, read_headlands(plan.map), plan.frame, 1.0)
    return build_book(plan.reference.trajectory, grown, HORIZON)


@dataclass
class TimedGate:
    """Refuses each headland for `refuse_s` after it was asked for; logs the calls."""

    refuse_s: dict[HeadlandKey, float]
    now_s: float = 0.0
    asked: dict[HeadlandKey, float] = field(default_factory=dict)
    log: list[tuple[float, str, HeadlandKey]] = field(default_factory=list)

    def request(self, headland: HeadlandKey) -> None:
        self.asked.setdefault(headland, self.now_s)
        self.log.append((self.now_s, "request", headland))

    def granted(self, headland: HeadlandKey) -> bool:
        asked = self.asked.get(headland)
        return asked is not None and self.now_s >= asked + self.refuse_s.get(headland, 0.0)

    def release(self, headland: HeadlandKey) -> None:
        self.asked.pop(headland, None)
        self.log.append((self.now_s, "release", headland))


def follow(book: ReferenceBook, gate: HeadlandGate, clock: TimedGate | None = None
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, GateCursor]:
    """Every step's book index, nominal index and holding flag, the vehicle taken to be
    exactly on the reference."""
    cursor = GateCursor(book, gate)
    pos = book.trajectory.position_ned_m
    here = pos[book.nominal_base]
    rows = []
    for count in range(100_000):
        if clock is not None:
            clock.now_s = count * book.nominal.dt_s
        j, k, holding = cursor.step(count, count * book.nominal.dt_s, float(here[0]),
                                    float(here[1]))
        rows.append((j, k, holding))
        here = pos[min(j, book.trajectory.samples - 1)]
        if not holding and k >= book.nominal.samples:
            break
    a = np.array(rows, dtype=int)
    return a[:, 0], a[:, 1], a[:, 2].astype(bool), cursor


def test_the_smoothstep_brakes_to_half_its_time() -> None:
    u = np.linspace(0.0, 1.0, 2001)
    s = smoothstep7(u)
    assert s[0] == 0.0 and s[-1] == 1.0 and np.all(np.diff(s) >= 0)
    assert smoothstep7_integral(np.array([1.0]))[0] == 0.5
    assert np.allclose(np.gradient(smoothstep7_integral(u), u), s, atol=1e-5)


def test_an_open_gate_flies_the_nominal_reference_sample_by_sample(book: ReferenceBook
                                                                   ) -> None:
    j, k, holding, cursor = follow(book, OpenGate())
    assert not holding.any()
    assert np.array_equal(j - book.nominal_base, np.arange(j.size))
    assert k[-1] == book.nominal.samples
    # every entry: headland (0, start) home's at take-off, (0, end) the turn, (0, start)
    # again at the end of lane 0
    assert [e.headland for e in cursor.entries] == [(0, "start"), (0, "end"), (0, "start")]
    assert [e.what for e in cursor.events] == ["request", "granted", "release", "request",
                                               "granted", "release", "request", "granted"]


def test_a_refused_headland_is_held_short_of_smoothly(book: ReferenceBook) -> None:
    gate = TimedGate({(0, "end"): 20.0, (0, "start"): 2.0})
    j, k, holding, _ = follow(book, gate, gate)
    tr = book.trajectory
    idx = np.minimum(j, tr.samples - 1)
    p = tr.position_ned_m[idx]
    dt = tr.dt_s
    # no jump: the sample moves at most the reference's top speed per step, and its velocity
    # changes at most as the nominal's own does between two steps
    assert np.max(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1)) <= 3.0 * dt * 1.02
    dv = np.abs(np.diff(tr.velocity_ned_m_s[idx], axis=0)).max()
    assert dv <= np.abs(np.diff(book.nominal.velocity_ned_m_s, axis=0)).max() + 1e-9
    assert np.abs(tr.snap_ned_m_s4[idx]).max() <= np.abs(book.nominal.snap_ned_m_s4).max() + 1e-6
    # the take-off waited 2 s on the ground; the turn's headland 20 s after its request
    t = np.arange(j.size) * dt
    (asked,) = [s for s, what, h in gate.log if what == "request" and h == (0, "end")]
    area = book.headlands[(0, "end")]
    inside = shapely.contains_xy(area, p[:, 0], p[:, 1])
    first_in = t[np.argmax(inside)]
    assert first_in >= asked + 20.0
    waiting = (t > asked + 12.0) & (t < asked + 20.0)
    assert holding[waiting].all()
    assert np.ptp(p[waiting, 0]) < 1e-9 and np.ptp(p[waiting, 1]) < 1e-9  # hovering still
    gap = shapely.distance(area, shapely.points(p[waiting, 0], p[waiting, 1]))
    assert np.all(gap >= 1.0 - 1e-6) and np.all(gap < 1.5)
    assert first_in - (asked + 20.0) < 6.0  # on again at once
    assert np.all(p[t < 2.0 - dt, 2] == p[0, 2])  # on the ground for the first 2 s
    # every headland released after it was left, one held at a time
    held: HeadlandKey | None = None
    for _, what, h in gate.log:
        if what == "request":
            assert held is None
            held = h
        else:
            assert held == h
            held = None
    assert k[-1] == book.nominal.samples and not holding[-1]


def test_headlands_too_close_for_a_stop_between_them_are_refused(book: ReferenceBook
                                                                 ) -> None:
    area = book.headlands[(0, "end")]
    with pytest.raises(CopterGateError, match="too closely on the route"):
        build_book(book.nominal, {(0, "end"): area, (0, "wide"): area.buffer(9.0)}, HORIZON)


def test_a_map_without_headlands_flies_alone_but_not_gated(tmp_path: Path) -> None:
    """A map folder from before the headland polygons: nothing to hold for with the open
    gate; any other gate needs them (MapFolderError naming rows.geojson)."""
    folder = tmp_path / "map"
    shutil.copytree(map_dir("angle_37"), folder)
    rows = folder / "rows.geojson"
    data = json.loads(rows.read_text())
    data["features"] = [f for f in data["features"]
                        if (f.get("properties") or {}).get("kind") != "headland"]
    rows.write_text(json.dumps(data))
    plan = plan_copter_flight(folder, home_beside_first_lane(folder, None, order=ORDER), None,
                              CopterReferenceSettings(return_height_agl_m=3.4), ORDER)
    assert headland_book(plan, HORIZON, GateSettings(), open_gate=True) is None
    with pytest.raises(MapFolderError, match=r"rows\.geojson.*no headland polygons"):
        headland_book(plan, HORIZON, GateSettings(), open_gate=False)
