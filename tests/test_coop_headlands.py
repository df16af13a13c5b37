"""The headland reservations' core (companion.coop.headlands): FIFO grants, one headland per
vehicle, release, a vehicle that disappears losing its holds; and, on random event sequences
(hypothesis), never two holders, no deadlock, no starvation."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.coop.headlands import ReservationError, Reservations
from companion.planning.cooperative import HeadlandKey

A: HeadlandKey = (0, "start")
B: HeadlandKey = (0, "end")


def table(*names: str) -> Reservations:
    r = Reservations(heartbeat_timeout_s=5.0)
    for n in names:
        r.join(n, 0.0)
    return r


def test_fifo_grants_and_release_hands_over() -> None:
    r = table("rover", "copter", "third")
    assert r.request("rover", A, 1.0) == ["rover"]
    assert r.request("copter", A, 2.0) == []
    assert r.request("third", A, 3.0) == []
    assert r.holder(A) == "rover" and r.queue(A) == ("copter", "third")
    assert r.state("copter").waiting == A and r.state("copter").held is None
    assert r.release("rover", A, 4.0) == ["rover", "copter"]
    assert r.holder(A) == "copter" and r.queue(A) == ("third",)
    assert r.release("copter", A, 5.0) == ["copter", "third"]
    assert [(v, h) for _, v, h in r.grants] == [("rover", A), ("copter", A), ("third", A)]


def test_one_headland_per_vehicle_and_idempotent_requests() -> None:
    r = table("rover")
    r.request("rover", A, 0.0)
    assert r.request("rover", A, 0.1) == []  # asking again: a no-op
    with pytest.raises(ReservationError, match="holds headland start of parcel 0"):
        r.request("rover", B, 0.2)
    assert r.release("rover", B, 0.3) == []  # not held: a no-op
    r.release("rover", A, 0.4)
    assert r.request("rover", B, 0.5) == ["rover"]


def test_a_waiter_may_withdraw_and_may_not_queue_twice() -> None:
    r = table("rover", "copter")
    r.request("rover", A, 0.0)
    r.request("copter", A, 0.0)
    with pytest.raises(ReservationError, match="waits for"):
        r.request("copter", B, 0.1)
    assert r.release("copter", A, 0.2) == ["copter"]
    assert r.queue(A) == () and r.state("copter").waiting is None


def test_a_vehicle_that_leaves_or_goes_silent_loses_its_holds() -> None:
    r = table("rover", "copter")
    r.request("rover", A, 0.0)
    r.request("copter", A, 0.0)
    assert r.leave("rover", 1.0) == ["copter"]
    assert r.holder(A) == "copter" and "rover" not in r.vehicles
    r.join("rover", 2.0)
    r.request("rover", A, 2.0)
    r.heard("rover", 6.0)
    assert r.next_deadline() == pytest.approx(5.0)  # the copter, last heard at 0
    gone, changed = r.expire(5.0)
    assert gone == ["copter"] and changed == ["rover"]
    assert r.holder(A) == "rover"
    assert r.expire(10.9) == ([], [])
    assert r.expire(11.0) == (["rover"], [])
    assert r.holder(A) is None


def test_bad_input_is_refused_in_one_line() -> None:
    r = table("rover")
    with pytest.raises(ReservationError, match="already connected"):
        r.join("rover", 0.0)
    with pytest.raises(ReservationError, match="unknown vehicle"):
        r.request("ghost", A, 0.0)
    with pytest.raises(ReservationError, match=r"\[parcel, side\]"):
        r.request("rover", (0, "middle"), 0.0)
    with pytest.raises(ReservationError, match="vehicle name"):
        r.join("", 0.0)


VEHICLES = ("rover", "copter", "plane")
KEYS: tuple[HeadlandKey, ...] = ((0, "start"), (0, "end"), (1, "start"))
events = st.lists(st.tuples(st.sampled_from(("request", "release", "leave", "tick")),
                            st.sampled_from(VEHICLES), st.sampled_from(KEYS)),
                  max_size=60)


def check_invariants(r: Reservations) -> None:
    holders: dict[str, HeadlandKey] = {}
    for key in KEYS:
        h = r.holder(key)
        q = r.queue(key)
        assert h not in q  # the holder never waits for its own headland
        assert len(set(q)) == len(q)
        if h is not None:
            assert h not in holders  # one headland per vehicle
            holders[h] = key
        # no idle headland with a queue: the head would have been granted
        assert not (h is None and q)
    for v in r.vehicles:
        s = r.state(v)
        assert s.held is None or s.waiting is None  # who waits holds nothing: no deadlock
        if s.waiting is not None:
            assert v in r.queue(s.waiting)


@settings(max_examples=300, deadline=None)
@given(events)
def test_random_sequences_keep_the_rule(seq: list[tuple[str, str, HeadlandKey]]) -> None:
    r = Reservations(heartbeat_timeout_s=3.0)
    now = 0.0
    for op, v, key in seq:
        now += 1.0
        if v not in r.vehicles and op != "tick":
            r.join(v, now)
        if op == "request":
            s = r.state(v)
            if (s.held or s.waiting) not in (None, key):
                with pytest.raises(ReservationError):
                    r.request(v, key, now)
            else:
                r.request(v, key, now)
        elif op == "release":
            r.release(v, key, now)
        elif op == "leave":
            r.leave(v, now)
        else:
            r.expire(now)
        check_invariants(r)


@settings(max_examples=200, deadline=None)
@given(st.permutations(list(VEHICLES)))
def test_fifo_no_starvation(order: list[str]) -> None:
    """Every vehicle queued for one headland is granted it, in the order it asked, after
    each holder before it releases once."""
    r = Reservations()
    for v in order:
        r.join(v, 0.0)
    for i, v in enumerate(order):
        r.request(v, A, float(i))
    served = []
    for step in range(len(order)):
        holder = r.holder(A)
        assert holder is not None
        served.append(holder)
        r.release(holder, A, 100.0 + step)
    assert served == order and r.holder(A) is None


def test_two_vehicles_crossing_each_others_headlands_never_deadlock() -> None:
    """Each holds one and wants the other's: the rule refuses the second request while the
    first is held, so each must release first, and both get through."""
    r = table("rover", "copter")
    r.request("rover", A, 0.0)
    r.request("copter", B, 0.0)
    for v, want in (("rover", B), ("copter", A)):
        with pytest.raises(ReservationError):
            r.request(v, want, 1.0)
    r.release("rover", A, 2.0)
    r.request("rover", B, 2.0)  # queued behind the copter, holding nothing
    r.release("copter", B, 3.0)
    assert r.holder(B) == "rover"
    r.request("copter", A, 3.0)
    assert r.holder(A) == "copter"
