"""The bridge's periodic loops and their schedulers, in the style of ros2_control's
controller manager: each loop is a step function with a period; a scheduler runs them on
absolute deadlines (t0 + k T) and records per-loop timing diagnostics.

Two schedulers, one set of step functions:
- RealtimeScheduler: wall clock (time.monotonic); each loop is its own asyncio task that
  waits on its own Deadlines: it sleeps to the next absolute deadline (on a timerfd where
  Linux has one: asyncio.sleep wakes up to 1 ms late, see timerfd.py); a deadline already
  missed by a whole period is skipped and counted as an overrun, never run in a burst (and
  a wake late again right after a skip runs the loop at once, so that it cannot starve).
  Deadlines is the one real-time deadline mechanism of the tree: the motor bench's SYNC
  loop (rover_hil/bench/procedure.py), which pauses between tests for SDO work and so
  cannot be a step function, waits on one too.
- LockstepScheduler: simulated clock; the loops run in one task in deadline order (the
  faster loop first at equal deadlines), as fast as the steps allow. With a far end in
  lockstep (it advances one SYNC period per SYNC frame) a run is deterministic.
Execution time is always measured on the wall clock; lateness only means something in real
time and is 0 in lockstep.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from rover_hil.runtime.timerfd import DeadlineTimer, open_timer

StepFn = Callable[[int, float], Awaitable[None]]  # (cycle index k, run time t_s)


@dataclass
class LoopStats:
    """Timing diagnostics of one loop: lateness (wake - deadline) and execution time."""

    name: str
    period_s: float
    lateness_ms: list[float] = field(default_factory=list)
    exec_ms: list[float] = field(default_factory=list)
    times_s: list[float] = field(default_factory=list)  # run time of each recorded cycle
    overruns: int = 0  # deadlines skipped because the loop was a whole period late
    consecutive_overruns: int = 0
    # Longest run of deadlines missed in a row since the supervisor last looked: a skip of
    # several at once is such a run, and it is over (reset) by the time the loop runs again.
    peak_consecutive: int = 0

    def take_peak(self) -> int:
        peak, self.peak_consecutive = self.peak_consecutive, 0
        return peak

    cycles: int = 0

    def record(self, lateness_s: float, exec_s: float, t_s: float = math.nan) -> None:
        self.cycles += 1
        self.times_s.append(t_s)
        self.lateness_ms.append(lateness_s * 1e3)
        self.exec_ms.append(exec_s * 1e3)

    def summary(self) -> dict:
        return {
            "period_ms": round(self.period_s * 1e3, 6),
            "cycles": self.cycles,
            "lateness_ms": percentiles(self.lateness_ms),
            "exec_ms": percentiles(self.exec_ms),
            "overruns": self.overruns,
        }


def percentiles(xs: Sequence[float], digits: int = 4) -> dict[str, float | None]:
    """p50, p99 and max of timing figures, rounded (all None for none): the loops' summary
    and the bench's SYNC record."""
    if len(xs) == 0:
        return {"p50": None, "p99": None, "max": None}
    a = np.asarray(xs, dtype=float)
    return {
        "p50": round(float(np.percentile(a, 50)), digits),
        "p99": round(float(np.percentile(a, 99)), digits),
        "max": round(float(a.max()), digits),
    }


@dataclass
class Loop:
    name: str
    period_s: float
    step: StepFn
    stats: LoopStats = field(init=False)

    def __post_init__(self) -> None:
        self.stats = LoopStats(self.name, self.period_s)


class StopRun(Exception):
    """Raised by a step to end the run normally (end of path, duration, safety stop)."""


class LockstepScheduler:
    """Runs loops in deadline order on simulated time; returns when a step raises StopRun."""

    def __init__(self, loops: list[Loop]) -> None:
        self.loops = sorted(loops, key=lambda lp: lp.period_s)

    async def run(self, max_time_s: float = math.inf) -> None:
        ks = [0] * len(self.loops)
        try:
            while True:
                # Next deadline over all loops; ties go to the faster (sensor) loop first.
                i = min(range(len(self.loops)), key=lambda j: (ks[j] * self.loops[j].period_s, j))
                loop = self.loops[i]
                t = ks[i] * loop.period_s
                if t > max_time_s:
                    return
                w0 = time.perf_counter()
                await loop.step(ks[i], t)
                loop.stats.record(0.0, time.perf_counter() - w0, t)
                ks[i] += 1
        except StopRun:
            return


class Wake(NamedTuple):
    """One deadline met by Deadlines.wait: cycle k of the schedule, its deadline and the
    clock when the wait returned (at or after the deadline, less than a period late)."""

    k: int
    deadline_s: float
    woke_s: float


class Deadlines:
    """Absolute deadlines t0 + k T of one loop on a monotonic clock. `wait` sleeps to the
    next one; a deadline the wake is a whole period late for is skipped and counted in
    `stats` (overruns, runs of them in a row), never caught up in a burst."""

    def __init__(
        self,
        stats: LoopStats,
        clock: Callable[[], float] = time.monotonic,
        t0: float | None = None,
    ) -> None:
        self.stats = stats
        self.period_s = stats.period_s
        self.clock = clock
        self.t0 = t0  # None: the first wait starts the schedule at once
        self.k = 0  # the next deadline's cycle index
        # A timerfd reads CLOCK_MONOTONIC: only for the real clock (tests inject their own).
        # Periodic on the loop's period: it is armed once per schedule, not every cycle.
        self.timer: DeadlineTimer | None = (
            open_timer(self.period_s) if clock is time.monotonic else None
        )

    def restart(self, t0: float | None = None) -> None:
        """A new schedule from `t0` (default: the next wait, at once). A pause between two
        schedules is not an overrun."""
        self.t0, self.k = t0, 0

    async def wait(self, max_time_s: float = math.inf) -> Wake:
        """Sleep to the next deadline not yet missed by a whole period (a wake late again
        after skipping returns at once, for the latest deadline passed); StopRun once its run
        time k T is past `max_time_s`."""
        if self.t0 is None:
            self.t0 = self.clock()
        period, stats = self.period_s, self.stats
        skipped = False  # this wait has skipped deadlines once already
        while True:
            k = self.k
            deadline = self.t0 + k * period
            if k * period > max_time_s:
                raise StopRun
            delay = deadline - self.clock()
            if delay > 0:
                if self.timer is not None:
                    await self.timer.sleep_until(deadline)
                else:
                    await asyncio.sleep(delay)
                # asyncio may wake a little early (timer granularity): never before the deadline.
                while self.clock() < deadline:
                    await asyncio.sleep(0)
            woke = self.clock()
            lateness = woke - deadline
            if lateness >= period:
                if not skipped:
                    # A whole period late: skip to the first deadline still in the future;
                    # the skipped ones are overruns.
                    self._overrun(int(lateness // period) + 1)
                    skipped = True
                    continue
                # Late again after a skip: a host whose wakes are always a period late would
                # otherwise never run the loop (nor the supervisor in it). Run now, for the
                # latest deadline passed; the ones before it are overruns.
                missed = int(lateness // period)
                self._overrun(missed)
                k += missed
                deadline += missed * period
                if k * period > max_time_s:
                    raise StopRun
            stats.consecutive_overruns = 0
            self.k = k + 1
            return Wake(k, deadline, woke)

    def _overrun(self, missed: int) -> None:
        stats = self.stats
        stats.overruns += missed
        stats.consecutive_overruns += missed
        stats.peak_consecutive = max(stats.peak_consecutive, stats.consecutive_overruns)
        self.k += missed

    def close(self) -> None:
        if self.timer is not None:
            self.timer.close()
            self.timer = None


class RealtimeScheduler:
    """Each loop in its own task on its own Deadlines on the wall clock."""

    def __init__(self, loops: list[Loop], clock: Callable[[], float] = time.monotonic) -> None:
        self.loops = loops
        self.clock = clock
        self.t0 = 0.0

    async def _run_loop(self, loop: Loop, max_time_s: float) -> None:
        deadlines = Deadlines(loop.stats, self.clock, self.t0)
        try:
            while True:
                w = await deadlines.wait(max_time_s)
                t = w.k * loop.period_s
                await loop.step(w.k, t)
                loop.stats.record(w.woke_s - w.deadline_s, self.clock() - w.woke_s, t)
        finally:
            deadlines.close()

    async def run(self, max_time_s: float = math.inf, t0: float | None = None) -> None:
        """`t0`: run time 0 on `clock` (default: now), e.g. read beside a wall-clock stamp."""
        self.t0 = self.clock() if t0 is None else t0
        tasks = [asyncio.create_task(self._run_loop(lp, max_time_s)) for lp in self.loops]
        try:
            done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_EXCEPTION)
            for t in done:
                exc = t.exception()
                if exc is not None and not isinstance(exc, StopRun):
                    raise exc
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
