"""Timing QP solves for the controller benchmarks: a wrapper that times every `solve` of a
`companion.control.qp` solver (wall and this thread's CPU, ns) and can keep the problems, and
the summary statistics the benchmarks print."""

from __future__ import annotations

import time

import numpy as np

from companion.control.qp import QpResult, QpSolver


class TimedSolver:
    """A solver whose `solve` calls are timed (wall and CPU, ns) and, with `keep`, whose QPs
    are kept (to re-solve them with another solver or a tight reference)."""

    def __init__(self, inner: QpSolver, keep: bool = False) -> None:
        self.inner, self.name = inner, inner.name
        self.wall: list[int] = []
        self.cpu: list[int] = []
        self.keep = keep
        self.problems: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]] = []

    def setup(self, h: np.ndarray, a: np.ndarray, var_lower: np.ndarray,
              var_upper: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> None:
        self.inner.setup(h, a, var_lower, var_upper, lower, upper)

    def solve(self, f: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> QpResult:
        c0, w0 = time.thread_time_ns(), time.perf_counter_ns()
        res = self.inner.solve(f, lower, upper)
        self.wall.append(time.perf_counter_ns() - w0)
        self.cpu.append(time.thread_time_ns() - c0)
        if self.keep:
            self.problems.append((f.copy(), lower.copy(), upper.copy(), res.y))
        return res

    def forget(self) -> None:
        self.inner.forget()


def stats_us(ns: list[int]) -> dict[str, float]:
    """Median, p99, max (µs) and count of durations in ns."""
    a = np.array(ns, dtype=float) / 1e3
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max()), "n": int(a.size)}
