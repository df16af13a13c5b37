"""The clock group's coordinator as a state machine (sitl.clockgroup.coordinator): the barrier,
drops, refusals and retries, datagram by datagram, wall time passed in."""

from __future__ import annotations

import pytest

from sitl.clockgroup.coordinator import Address, Coordinator, GroupSettings, Outgoing
from sitl.clockgroup.wire import Datagram, Kind, unpack
from sitl.errors import ClockGroupError, SettingsError

A: Address = ("127.0.0.1", 5001)
B: Address = ("127.0.0.1", 5002)
C: Address = ("127.0.0.1", 5003)
STEP = 10_000


def to(out: Outgoing, address: Address) -> list[Datagram]:
    return [unpack(data) for data, where in out if where == address]


def join(core: Coordinator, member: int, address: Address, now_s: float = 0.0,
         name: str = "rover4ws") -> Outgoing:
    return core.on_datagram(Datagram(Kind.JOIN, member, 0, STEP, name).pack(), address, now_s)


def report(core: Coordinator, member: int, address: Address, time_us: int,
           now_s: float = 0.0) -> Outgoing:
    return core.on_datagram(Datagram(Kind.REPORT, member, time_us).pack(), address, now_s)


def grants(out: Outgoing, address: Address) -> list[int]:
    return [d.value_us for d in to(out, address) if d.kind is Kind.GRANT]


def started(n: int = 3, quantum_us: int = STEP, timeout_s: float = 5.0) -> Coordinator:
    core = Coordinator(GroupSettings(n, quantum_us, timeout_s), 0.0)
    for i, address in enumerate((A, B, C)[:n], start=1):
        join(core, i, address)
    return core


def test_the_wire_format_round_trips_and_refuses_strangers() -> None:
    d = Datagram(Kind.JOIN, 7, 123_456_789_000, 10_000, "plane")
    assert unpack(d.pack()) == d
    with pytest.raises(ClockGroupError, match="not a clock-group datagram"):
        unpack(b"\xfd\x09" + bytes(30))  # a MAVLink frame sent to the wrong port
    with pytest.raises(ClockGroupError, match="unknown datagram kind 99"):
        unpack(b"SCG1" + bytes([99]) + bytes(15))


def test_the_group_starts_when_all_have_joined_and_then_refuses_latecomers() -> None:
    core = Coordinator(GroupSettings(2), 0.0)
    first = join(core, 1, A)
    assert [d.kind for d in to(first, A)] == [Kind.WELCOME] and not core.started
    assert grants(report(core, 1, A, 0), A) == [0]  # waiting for the start: still answered
    second = join(core, 2, B)
    assert core.started and grants(second, A) == [STEP] and grants(second, B) == [STEP]
    late = to(join(core, 3, C), C)
    assert [d.kind for d in late] == [Kind.REJECT] and "before the start" in late[0].text
    taken = to(core.on_datagram(Datagram(Kind.JOIN, 1, 0, STEP, "x").pack(), C, 0.0), C)
    assert taken[0].kind is Kind.REJECT and "taken by 127.0.0.1:5001" in taken[0].text


def test_the_horizon_follows_the_slowest_member() -> None:
    core = started()
    assert core.horizon_us == STEP
    # A and B reach the horizon: nothing moves until C does
    assert report(core, 1, A, STEP) == [] and report(core, 2, B, STEP) == []
    out = report(core, 3, C, STEP)
    assert core.horizon_us == 2 * STEP
    assert grants(out, A) == grants(out, B) == grants(out, C) == [2 * STEP]


def test_a_wider_quantum_lets_members_run_ahead_by_that_much_only() -> None:
    core = started(n=2, quantum_us=5 * STEP)
    assert core.horizon_us == 5 * STEP
    report(core, 1, A, 5 * STEP)
    out = report(core, 2, B, 2 * STEP)  # B reports early (it may): the horizon moves with it
    assert core.horizon_us == 7 * STEP and grants(out, A) == [7 * STEP]


def test_a_repeated_report_gets_the_grant_again() -> None:
    core = started(n=2)
    report(core, 1, A, STEP)
    assert grants(report(core, 1, A, STEP, now_s=0.25), A) == [STEP]  # still waiting for B
    report(core, 2, B, STEP)
    assert grants(report(core, 2, B, STEP, now_s=0.3), B) == [2 * STEP]  # its grant was lost


def test_a_member_that_stops_reporting_is_dropped_and_the_rest_go_on() -> None:
    core = started(timeout_s=2.0)
    report(core, 1, A, STEP, now_s=0.1)
    report(core, 2, B, STEP, now_s=0.1)
    assert core.next_deadline_s() == pytest.approx(2.0)  # C owes progress since the start
    assert core.on_timer(1.9) == []
    out = core.on_timer(2.0)
    assert [d.kind for d in to(out, C)] == [Kind.DROPPED]
    assert core.horizon_us == 2 * STEP and grants(out, A) == grants(out, B) == [2 * STEP]
    assert any("dropped member 3" in line for line in core.log)
    # the dropped member comes back: it is told, and the group is not held by it
    back = to(report(core, 3, C, STEP, now_s=2.5), C)
    assert [d.kind for d in back] == [Kind.DROPPED] and "no progress" in back[0].text
    assert 3 not in core.members


def test_a_waiting_member_is_never_dropped_for_waiting() -> None:
    core = started(n=2, timeout_s=2.0)
    report(core, 1, A, STEP, now_s=0.0)  # A waits at the horizon; B is still on its way
    for k in range(1, 8):
        report(core, 1, A, STEP, now_s=0.25 * k)  # A's repeats
        assert core.on_timer(0.25 * k) == []
    out = core.on_timer(2.0)  # B owed progress for the whole timeout: B goes, A stays
    assert set(core.members) == {1} and grants(out, A) == [2 * STEP]


def test_leaving_ends_the_group_when_the_last_member_goes() -> None:
    core = started(n=2)
    out = core.on_datagram(Datagram(Kind.LEAVE, 2, 0).pack(), B, 1.0)
    assert core.horizon_us == STEP and grants(out, A) == []  # A already had the horizon
    core.on_datagram(Datagram(Kind.LEAVE, 1, 0).pack(), A, 1.0)
    assert core.finished and core.failure is None


def test_after_the_join_timeout_the_group_starts_with_those_present_or_fails() -> None:
    core = Coordinator(GroupSettings(3, join_timeout_s=10.0), 0.0)
    join(core, 1, A)
    assert core.on_timer(9.0) == [] and not core.started
    out = core.on_timer(10.0)
    assert core.started and grants(out, A) == [STEP]
    assert "only 1 of 3 members" in core.log[-2]
    empty = Coordinator(GroupSettings(3, join_timeout_s=10.0), 0.0)
    empty.on_timer(10.0)
    assert empty.finished and empty.failure == "no member joined in 10 s"


def test_stray_datagrams_are_ignored() -> None:
    core = started(n=1)
    assert core.on_datagram(b"hello", A, 0.0) == []


@pytest.mark.parametrize("kwargs", [{"members": 0}, {"members": 1, "quantum_us": 0},
                                    {"members": 1, "member_timeout_s": 0.0},
                                    {"members": 1, "join_timeout_s": float("nan")}])
def test_bad_settings_are_refused(kwargs: dict[str, float]) -> None:
    with pytest.raises(SettingsError, match="clock group"):
        GroupSettings(**kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize(("argv", "words"), [
    (["clock-group"], "the following arguments are required: --members"),
    (["clock-group", "--members", "0"], "members must be 1..255"),
    (["clock-group", "--members", "2", "--listen", "localhost"], "--listen: expected HOST:PORT"),
    (["clock-group", "--members", "2", "--quantum-ms", "0"], "--quantum-ms must be"),
    (["--vehicle", "rover4ws", "--autopilot", "px4", "--connect", "udpin:127.0.0.1:0",
      "--clock-group", "127.0.0.1:0"], "--clock-group: port 0 is not 1..65535"),
])
def test_bad_arguments_are_one_line_and_exit_2(argv: list[str], words: str,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    from sitl.cli import main
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1
