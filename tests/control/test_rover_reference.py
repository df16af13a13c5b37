"""The controller's reference: validation with clear messages, pieces at cusps, and the
monotone closest-point search (no jump to the next lane, none back, none across a cusp)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.control.errors import ControlSettingsError
from companion.control.rover_closed_loop import Section, headland_u_turn, reference_from_sections
from companion.control.rover_reference import ReferenceTracker, RoverReference


def _line(n: int = 5) -> dict[str, np.ndarray]:
    return {"t": np.arange(n, dtype=float), "x": np.arange(n, dtype=float),
            "y": np.zeros(n), "theta": np.zeros(n), "v": np.ones(n), "curvature": np.zeros(n)}


def test_from_arrays_accepts_plain_arrays() -> None:
    ref = RoverReference.from_arrays(**_line())
    assert ref.length_m == 4.0 and ref.pieces == ((0, 3),)
    assert ref.sideslip_rad.tolist() == [0.0] * 5


@pytest.mark.parametrize(("change", "message"), [
    ({"y": np.zeros(4)}, r"y has 4 samples, t has 5"),
    ({"theta": np.array([0.0, 0.0, np.nan, 0.0, 0.0])}, r"theta\[2\] is not finite"),
    ({"t": np.array([0.0, 1.0, 0.5, 2.0, 3.0])}, r"t must be non-decreasing \(t\[2\]"),
    ({"x": np.zeros(5)}, r"two samples at least 1 mm apart"),
    ({"v": np.ones((5, 1))}, r"v must be one-dimensional"),
])
def test_bad_references_say_what_and_where(change: dict[str, np.ndarray],
                                           message: str) -> None:
    cols = _line()
    cols.update(change)
    with pytest.raises(ControlSettingsError, match=message):
        RoverReference.from_arrays(**cols)


def test_cusps_split_the_reference_into_pieces() -> None:
    ref = reference_from_sections([Section(2.0), Section(1.5, 0.3, 0.5, -1), Section(1.0)])
    assert len(ref.pieces) == 3
    assert [int(ref.direction[a]) for a, _ in ref.pieces] == [1, -1, 1]
    assert ref.piece_end_s_m(0) == pytest.approx(2.0)
    # the reference's speed comes to rest at each cusp
    for first, _ in ref.pieces[1:]:
        assert ref.speed_m_s[first] == 0.0


def test_the_search_does_not_jump_to_the_next_lane() -> None:
    """At the end of a lane, 2 m from the next one (a tight U-turn), a rover pushed 1.2 m
    towards it still projects on its own lane: the next lane is metres ahead along the path."""
    ref = reference_from_sections(headland_u_turn(1.0, lane_m=6.0))
    tracker = ReferenceTracker(ref)
    for x in np.arange(0.0, 5.0, 0.1):
        tracker.project(float(x), 0.0, 0.0)
    p = tracker.project(5.0, 1.2, 0.0)
    assert p.s_m == pytest.approx(5.0, abs=0.05)
    assert p.lateral_error_m == pytest.approx(1.2, abs=1e-6)
    assert p.heading_error_rad == pytest.approx(0.0, abs=1e-9)


def test_the_search_never_goes_back() -> None:
    ref = reference_from_sections([Section(10.0)])
    tracker = ReferenceTracker(ref)
    tracker.project(6.0, 0.0, 0.0)  # catches up 2 m a call from the start
    seg = [tracker.project(6.0, 0.0, 0.0).segment for _ in range(4)]
    back = tracker.project(3.0, 0.0, 0.0)
    assert back.segment >= seg[-1] and back.s_m > 5.9


def test_the_search_stops_at_a_cusp_until_the_next_piece() -> None:
    ref = reference_from_sections([Section(2.0), Section(2.0, 0.0, 0.5, -1)])
    tracker = ReferenceTracker(ref)
    for x in np.arange(0.0, 2.3, 0.05):
        p = tracker.project(float(x), 0.0, 0.0)
    assert p.piece == 0 and p.remaining_m == pytest.approx(-0.25, abs=1e-6)  # overshoot
    assert tracker.next_piece()
    p = tracker.project(2.25, 0.0, 0.0)
    assert p.piece == 1 and p.direction == -1 and p.last_piece
    assert p.s_m == pytest.approx(ref.piece_end_s_m(0) - 0.25, abs=1e-6)  # behind its start
    assert not tracker.next_piece()


def test_lateral_error_is_left_of_the_direction_of_travel() -> None:
    fwd = ReferenceTracker(reference_from_sections([Section(5.0)]))
    assert fwd.project(1.0, 0.3, 0.1).lateral_error_m == pytest.approx(0.3)
    assert fwd.project(1.0, 0.3, 0.1).heading_error_rad == pytest.approx(0.1)
    back = ReferenceTracker(reference_from_sections([Section(5.0, 0.0, 1.0, -1)]))
    p = back.project(-1.0, 0.3, 0.1)  # driving towards -x: left is -y
    assert p.lateral_error_m == pytest.approx(-0.3) and p.direction == -1


def test_feed_forward_is_read_within_the_piece() -> None:
    ref = reference_from_sections([Section(2.0, 0.0), Section(math.pi, 0.5)])
    tracker = ReferenceTracker(ref)
    assert tracker.feed_forward(1.0)[1] == 0.0
    assert tracker.feed_forward(0.0)[2] == 0.0 < tracker.feed_forward(1.0)[2]  # |v| ramps
    assert tracker.feed_forward(3.0)[1] == pytest.approx(0.5)
    assert tracker.feed_forward(100.0)[1] == pytest.approx(0.5)  # held at the end
