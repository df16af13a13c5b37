"""The rover's headland gate logic without a vehicle (companion.jobs.rover_gate): the visits of
a route through two headlands, when it asks and releases, the stop profile while not granted,
the smooth resume, a route with no room to stop between two headlands, a lost gate."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import box

from companion.coop.gate import OpenGate
from companion.jobs.rover_gate import (
    GateSettings,
    HeadlandGating,
    HeadlandGeometryError,
    headland_visits,
)
from companion.planning.cooperative import Headland, HeadlandKey

START: HeadlandKey = (0, "start")
END: HeadlandKey = (0, "end")
#: a lane along y = 0 from x = 0 to 30 between a start headland (x < 3) and an end one
#: (x from 27 to 50); the route starts at x = 1 (inside the start headland), ends at x = 55
HEADLANDS = (Headland(0, "start", box(-10.0, -5.0, 3.0, 5.0)),
             Headland(0, "end", box(27.0, -5.0, 50.0, 5.0)))


def route(x0: float = 1.0, x1: float = 55.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x = np.arange(x0, x1 + 1e-9, 0.1)
    return x, np.zeros_like(x), x - x0


class FakeGate:
    """Grants what `free` allows; records every op."""

    def __init__(self) -> None:
        self.free: set[HeadlandKey] = {START}
        self.asked: list[HeadlandKey] = []
        self.ops: list[tuple[str, HeadlandKey]] = []
        self.lost: str | None = None

    def request(self, h: HeadlandKey) -> None:
        self.ops.append(("request", h))
        self.asked.append(h)

    def granted(self, h: HeadlandKey) -> bool:
        return self.lost is None and h in self.asked and h in self.free

    def release(self, h: HeadlandKey) -> None:
        self.ops.append(("release", h))


def test_visits_of_a_route_through_two_headlands() -> None:
    s = GateSettings()
    x, y, local_s = route()
    start, end = headland_visits(x, y, local_s, (0.0, 0.0), HEADLANDS, s)
    assert start.headland == START and start.i_in == 0
    assert start.s_out_m == pytest.approx(3.0 + s.margin_m - 1.0, abs=0.11)
    assert start.request_s_m == -math.inf  # it stands there: asked at once
    assert end.headland == END
    assert end.s_in_m == pytest.approx(27.0 - s.margin_m - 1.0, abs=0.11)
    assert end.stop_s_m == pytest.approx(end.s_in_m - s.stop_short_m)
    assert end.request_s_m == pytest.approx(end.s_in_m - s.request_ahead_m)
    assert end.stop_xy[0] == pytest.approx(1.0 + end.stop_s_m, abs=0.11)


def test_no_room_to_stop_between_two_headlands_is_refused() -> None:
    close = (HEADLANDS[0], Headland(0, "end", box(4.5, -5.0, 50.0, 5.0)))
    x, y, local_s = route()
    with pytest.raises(HeadlandGeometryError, match="no room to stop"):
        headland_visits(x, y, local_s, (0.0, 0.0), close, GateSettings())


def drive(gating: HeadlandGating, gate: FakeGate, grant_end_at_s: float | None,
          speed_m_s: float = 1.2, dt: float = 0.02, until_s: float = 90.0,
          lose_at_s: float | None = None) -> list[tuple[float, float, float]]:
    """A point rover at the commanded speed (min(route speed, limit)), no lag: (t, s, v)."""
    s_m, t = 0.0, 0.0
    out = []
    v = 0.0
    while t < until_s and s_m < 52.0:
        if grant_end_at_s is not None and t >= grant_end_at_s:
            gate.free.add(END)
        if lose_at_s is not None and t >= lose_at_s:
            gate.lost = "the headland gate at 127.0.0.1:1 closed the connection"
        limit = gating.step(t, s_m, v)
        v = min(speed_m_s, limit)
        out.append((t, s_m, v))
        s_m += v * dt
        t += dt
    return out


def test_the_rover_stops_short_waits_and_resumes_smoothly() -> None:
    s = GateSettings()
    x, y, local_s = route()
    visits = headland_visits(x, y, local_s, (0.0, 0.0), HEADLANDS, s)
    gate = FakeGate()
    syncs: list[float] = []
    gating = HeadlandGating(visits, gate, s, 1.2, on_sync=lambda: syncs.append(0.0))
    trace = np.array(drive(gating, gate, grant_end_at_s=40.0))
    t, pos, v = trace.T
    end = visits[1]
    # asked once, in order: the start at once, the end 8 m ahead, after releasing the start
    assert gate.ops == [("request", START), ("release", START), ("request", END),
                        ("release", END)]
    # never past the stop point before the grant, at rest there for a while
    before = t < 40.0
    assert pos[before].max() <= end.stop_s_m + 1e-3  # Euler steps on the sqrt profile
    assert pos[before].max() > end.stop_s_m - 0.05
    assert (v[before] == 0.0).sum() * 0.02 > 10.0
    # smooth both ways: no jump in the speed (the last step to rest within 2x the brake)
    dv = np.diff(v) / 0.02
    assert dv.min() >= -2.0 * s.brake_m_s2
    assert dv.max() <= s.resume_m_s2 + 1e-9
    # through after the grant, released once inside the next lane (s past the exit + 0.5 m)
    assert pos[-1] > 51.9
    log = gating.log[1]
    assert log.granted_s is not None and log.granted_s == pytest.approx(40.0, abs=0.021)
    assert log.held_from_s is not None and log.held_from_s < log.granted_s
    assert log.stopped_s > 10.0
    # every held step asked for a sync (one per step while held)
    assert len(syncs) >= (log.granted_s - log.held_from_s) / 0.02 - 1


def test_braking_begins_where_the_profile_meets_the_speed() -> None:
    s = GateSettings()
    x, y, local_s = route()
    visits = headland_visits(x, y, local_s, (0.0, 0.0), HEADLANDS, s)
    gate = FakeGate()
    gating = HeadlandGating(visits, gate, s, 1.2)
    trace = np.array(drive(gating, gate, grant_end_at_s=None, until_s=60.0))
    _, pos, v = trace.T
    first_slow = int(np.argmax((v < 1.2) & (pos > 5.0)))
    expected = visits[1].stop_s_m - 1.2 ** 2 / (2 * s.brake_m_s2)
    assert pos[first_slow] == pytest.approx(expected, abs=0.05)


def test_a_lost_gate_stops_the_rover_short_and_says_why() -> None:
    s = GateSettings()
    x, y, local_s = route()
    visits = headland_visits(x, y, local_s, (0.0, 0.0), HEADLANDS, s)
    gate = FakeGate()
    gating = HeadlandGating(visits, gate, s, 1.2)
    trace = np.array(drive(gating, gate, grant_end_at_s=None, until_s=60.0, lose_at_s=5.0))
    assert gating.log[0].granted_s == 0.0  # the start headland was granted before
    assert gating.failure is not None and "closed the connection" in gating.failure
    assert trace[:, 1].max() <= visits[1].stop_s_m + 1e-3


def test_an_open_gate_never_slows_the_rover() -> None:
    s = GateSettings()
    x, y, local_s = route()
    visits = headland_visits(x, y, local_s, (0.0, 0.0), HEADLANDS, s)
    gating = HeadlandGating(visits, OpenGate(), s, 1.2)
    for k in range(3000):
        assert gating.step(k * 0.02, k * 0.02 * 1.2, 1.2) == math.inf
    assert gating.released_all()
