"""The Dask cluster the tiled map build runs on, and what it measures on its workers.

`dask_client` gives a `distributed.Client`: to a `LocalCluster` of `workers` single-threaded
workers by default (worker processes, so that each worker's memory is its own; threads in
this process with ``processes=False``, cheaper to start), or to the scheduler at an address
(``tcp://host:8786``): then the workers are whatever that cluster has, and they must see the
build's work folder at the same path (a shared file system), since tiles are spilled there.

An address that cannot be parsed is a `ValueError` (exit 2 at the CLI); a scheduler that does
not answer within `timeout_s` is a `SchedulerError` (exit 1: the command was right, the
cluster is not there).

Peak memory per worker: the RSS high-water mark (Linux ``VmHWM``) of each worker process,
reset when the build starts (writing 5 to ``/proc/self/clear_refs``, Linux >= 4.0), so a
long-lived worker of a real cluster reports this build's peak; elsewhere the process's
lifetime peak (``ru_maxrss``).
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import os
import resource
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from companion.mapping.errors import SchedulerError


@dataclass(frozen=True)
class ClusterSettings:
    """`scheduler`: an address, or None for a LocalCluster of `workers` workers (default:
    one per CPU); `timeout_s`: how long to wait for the scheduler and its workers."""

    scheduler: str | None = None
    workers: int | None = None
    processes: bool = True
    timeout_s: float = 10.0

    def __post_init__(self) -> None:
        if self.workers is not None and self.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {self.workers}")
        if not self.timeout_s > 0.0:
            raise ValueError("the scheduler timeout must be > 0 s")


def _probe(address: str, timeout_s: float) -> None:
    from distributed.comm import connect

    async def knock() -> None:
        comm = await connect(address, timeout=timeout_s)
        await comm.close()

    asyncio.run(knock())


def _quiet_unraisable(hook: Any) -> None:  # pragma: no cover - only on a failed Client
    return None


@contextlib.contextmanager
def dask_client(settings: ClusterSettings) -> Iterator[Any]:
    """A connected `distributed.Client` (module docstring), closed on exit."""
    from distributed import Client, LocalCluster
    from distributed.comm.addressing import normalize_address

    if settings.scheduler is None:
        n = settings.workers or os.cpu_count() or 1
        # no dashboard; the scheduler's HTTP server (always started) on a free loopback
        # port, not 8787: another cluster on the machine holding 8787 makes it warn
        cluster = LocalCluster(n_workers=n, threads_per_worker=1,
                               processes=settings.processes, dashboard_address=None,
                               scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                               silence_logs=logging.ERROR)
        try:
            client = Client(cluster, set_as_default=False)
            try:
                yield client
            finally:
                client.close()
        finally:
            cluster.close()
        return
    try:
        address = normalize_address(settings.scheduler)
    except ValueError as exc:
        raise ValueError(f"--scheduler {settings.scheduler!r}: {exc}") from exc
    try:
        _probe(address, settings.timeout_s)
    except ValueError as exc:
        raise ValueError(f"--scheduler {settings.scheduler!r}: {exc}") from exc
    except OSError as exc:
        raise SchedulerError(settings.scheduler, f"no Dask scheduler answers within "
                                                 f"{settings.timeout_s:g} s ({exc})") from exc
    try:
        client = Client(address, timeout=settings.timeout_s, set_as_default=False)
    except OSError as exc:
        # the half-made Client complains when collected: keep that off the user's screen
        previous = sys.unraisablehook
        sys.unraisablehook = _quiet_unraisable
        try:
            gc.collect()
        finally:
            sys.unraisablehook = previous
        raise SchedulerError(settings.scheduler, f"not a Dask scheduler, or it does not "
                                                 f"answer: {exc}") from exc
    try:
        want = settings.workers or 1
        try:
            client.wait_for_workers(want, timeout=settings.timeout_s)
        except TimeoutError as exc:
            have = len(client.scheduler_info().get("workers", {}))
            raise SchedulerError(settings.scheduler, f"{have} worker(s) after "
                                                     f"{settings.timeout_s:g} s, "
                                                     f"{want} needed") from exc
        yield client
    finally:
        client.close()


# --------------------------------------------------------------------------------------------
# Worker-side probes (run with `client.run`, so module-level functions)


def _status_kib(field: str) -> float | None:
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith(field + ":"):
                    return float(line.split()[1])
    except OSError:
        return None
    return None


def reset_peak_rss() -> dict[str, Any]:
    """Reset this process's RSS high-water mark; its pid and current RSS (MB)."""
    reset = False
    try:
        with open("/proc/self/clear_refs", "w") as refs:
            refs.write("5")
        reset = True
    except OSError:
        pass
    rss = _status_kib("VmRSS")
    return {"pid": os.getpid(), "rss_mb": None if rss is None else round(rss / 1024.0, 1),
            "peak_reset": reset}


def peak_rss_mb() -> float:
    """This process's RSS high-water mark, MB (since `reset_peak_rss` where it worked)."""
    hwm = _status_kib("VmHWM")
    if hwm is not None:
        return hwm / 1024.0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024.0 * 1024.0) if sys.platform == "darwin" else peak / 1024.0
