"""Simulation time: real time, `--speedup K`, or `--lockstep`.

The simulator's clock rules: the plant advances by fixed steps, and every published state carries
the simulated time (`time_usec`, `time_boot_ms`). The clock decides how that time relates to the
wall clock:

- real time / speed-up K: after each step, sleep until the wall clock has caught up with
  simulated time / K (`RealTimePacer`). If the simulation falls behind by more than `max_lag_s`
  (a slow machine), the pace is re-anchored rather than sprinting to catch up, so time stays
  smooth. The speed-up can change while running (`SimClock.set_speedup`, the SIM_SPEEDUP
  parameter).
- lockstep: never sleep for pacing. Each published state that an offboard controller must answer
  opens a `LockstepGate`; the simulation waits, up to `lockstep_timeout_s` of wall-clock time,
  for the command stamped with that state's time. The loop is then as deterministic as the
  controller and runs as fast as both processes allow. With `spin_s` > 0 the gate polls the
  event loop for up to that long before blocking (off by default: it keeps a core busy).
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Literal

from sitl.errors import SettingsError

ClockMode = Literal["realtime", "speedup", "lockstep"]


@dataclass(frozen=True, slots=True)
class ClockSettings:
    mode: ClockMode = "realtime"
    speedup: float = 1.0  # used when mode == "speedup"
    lockstep_timeout_s: float = 1.0  # wall-clock wait for an answer before stepping on
    max_lag_s: float = 0.5
    #: lockstep: how long the gate polls the event loop before blocking for an answer. 0 (the
    #: default) never polls. A poll saves the wake-up of a blocked process, which on some VMs
    #: costs more than the round trip, at the price of a busy core (benchmarks/bench_lockstep.py).
    spin_s: float = 0.0

    def __post_init__(self) -> None:
        if self.mode not in ("realtime", "speedup", "lockstep"):
            raise SettingsError(
                f"clock mode must be realtime, speedup or lockstep, not {self.mode!r}")
        if not (math.isfinite(self.speedup) and self.speedup > 0):
            raise SettingsError(f"speedup must be > 0, got {self.speedup}")
        if not self.lockstep_timeout_s > 0:
            raise SettingsError("lockstep_timeout_s must be > 0")
        if not (math.isfinite(self.spin_s) and 0 <= self.spin_s < self.lockstep_timeout_s):
            raise SettingsError(
                f"spin_s must be >= 0 and below lockstep_timeout_s, got {self.spin_s}")

    @property
    def rate(self) -> float:
        """Simulated seconds per wall second (inf in lockstep)."""
        if self.mode == "lockstep":
            return float("inf")
        return self.speedup if self.mode == "speedup" else 1.0


class RealTimePacer:
    """Keeps simulated time at `rate` times the wall clock, from an anchor taken at the first
    call (and again after `reset`, a change of rate, or falling behind by more than
    `max_lag_s`)."""

    def __init__(self, max_lag_s: float = 0.5) -> None:
        self.max_lag_s = max_lag_s
        self._anchor: tuple[float, float, float] | None = None  # wall, sim, rate

    def reset(self) -> None:
        self._anchor = None

    async def pace(self, sim_s: float, rate: float = 1.0) -> None:
        now = time.monotonic()
        anchor = self._anchor
        if anchor is None or anchor[2] != rate:
            anchor = self._anchor = (now, sim_s, rate)
        ahead = anchor[0] + (sim_s - anchor[1]) / rate - now
        if ahead > 0:
            await asyncio.sleep(ahead)
            return
        if -ahead > self.max_lag_s:  # fell behind: re-anchor instead of sprinting
            self._anchor = (now, sim_s, rate)
        await asyncio.sleep(0)


class SimClock:
    """Fixed-step simulated time and its pacing against the wall clock."""

    def __init__(self, dt_s: float, settings: ClockSettings = ClockSettings()) -> None:
        if not dt_s > 0:
            raise SettingsError("dt_s must be > 0")
        self.dt_s = dt_s
        self.settings = settings
        self.steps = 0
        self._pacer = RealTimePacer(settings.max_lag_s)

    @property
    def time_s(self) -> float:
        # steps * dt, not a running sum: no drift, and identical across runs
        return self.steps * self.dt_s

    @property
    def time_usec(self) -> int:
        return round(self.steps * self.dt_s * 1e6)

    @property
    def time_boot_ms(self) -> int:
        return round(self.steps * self.dt_s * 1e3)

    @property
    def speedup(self) -> float:
        """The speed-up now: 1 in real time, K at `--speedup K`; 1 in lockstep, where there is
        none (the loop runs as fast as it is answered, and at real time when it is not)."""
        return self.settings.speedup if self.settings.mode == "speedup" else 1.0

    def set_speedup(self, speedup: float) -> None:
        """Run at `speedup` times real time from now on (ValueError in lockstep, or if not a
        finite number > 0)."""
        if self.settings.mode == "lockstep":
            raise SettingsError("lockstep has no speed-up: it runs as fast as it is answered")
        self.settings = dataclasses.replace(
            self.settings, mode="realtime" if speedup == 1.0 else "speedup", speedup=speedup)

    def tick(self) -> None:
        self.steps += 1

    async def pace(self) -> None:
        """Sleep as long as real time / speed-up needs; in lockstep only yield to the loop."""
        rate = self.settings.rate
        if rate == float("inf"):
            await asyncio.sleep(0)
            return
        await self._pacer.pace(self.time_s, rate)
class LockstepGate:
    """Matches published states with the commands that answer them (by time_usec).

    The simulator calls `publish(time_usec)` when it sends a state the controller must answer,
    then `await wait()`; the link's receive path calls `answer(time_usec)` for each command it
    applies. `wait` returns True when the answer came, False after the wall-clock timeout (the
    simulation steps on with the last command, and `missed` counts it).
    """

    def __init__(self, timeout_s: float, spin_s: float = 0.0) -> None:
        self.timeout_s = timeout_s
        self.spin_s = spin_s
        self.missed = 0
        self.answered = 0
        self._pending: int | None = None
        # one future per wait and a plain loop timer for its timeout: a third of the CPU of
        # an Event under asyncio.timeout, and the gate waits once per published state
        self._waiter: asyncio.Future[bool] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    def publish(self, time_usec: int) -> None:
        self._pending = time_usec

    def answer(self, time_usec: int) -> None:
        # Only the answer to the pending state counts: a late answer to an older one must not
        # release the step, or the run would depend on timing (lockstep is for determinism).
        # Commands stamped in ms (time_boot_ms * 1000) match states published on whole ms.
        if self._pending is not None and time_usec == self._pending:
            self._pending = None
            self.answered += 1
            waiter = self._waiter
            if waiter is not None and not waiter.done():
                waiter.set_result(True)

    async def wait(self) -> bool:
        if self._pending is None:
            return True
        if self.spin_s > 0:
            # Opt-in (ClockSettings.spin_s): poll the loop before blocking, which saves the
            # wake-up of a blocked process when the answer comes within a few hundred µs, at
            # the price of a busy core. The future below is still what a slow answer is
            # waited on; the poll is on purpose (hence the noqa).
            running = asyncio.get_running_loop()
            spin_until = running.time() + self.spin_s
            while self._pending is not None and running.time() < spin_until:  # noqa: ASYNC110
                await asyncio.sleep(0)
            if self._pending is None:
                return True
        loop = self._loop
        if loop is None:  # looked up once: each lookup costs a getpid() syscall
            loop = self._loop = asyncio.get_running_loop()
        waiter = self._waiter = loop.create_future()
        timer = loop.call_later(self.timeout_s, self._expire, waiter)
        try:
            return await waiter
        finally:
            timer.cancel()
            self._waiter = None

    def _expire(self, waiter: asyncio.Future[bool]) -> None:
        """The wall-clock timeout of a wait: the step goes on without the answer."""
        if not waiter.done():
            self._pending = None
            self.missed += 1
            waiter.set_result(False)
