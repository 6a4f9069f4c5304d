"""The real-time scheduler's timerfd sleep: never early, a past deadline returns at once, a
stale expiry does not end the next sleep early, and the scheduler uses it on the real clock."""

from __future__ import annotations

import asyncio
import select
import sys
import time

import pytest

from rover_hil.runtime import loops
from rover_hil.runtime.timerfd import open_timer

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="timerfd is Linux only")


def test_sleep_until_never_wakes_before_the_deadline() -> None:
    timer = open_timer()
    assert timer is not None

    async def run() -> list[float]:
        early = []
        t0 = time.monotonic()
        for k in range(1, 21):
            deadline = t0 + k * 0.005
            await timer.sleep_until(deadline)
            early.append(deadline - time.monotonic())
        return early

    try:
        early = asyncio.run(run())
    finally:
        timer.close()
    assert max(early) <= 0.0


def test_a_past_deadline_returns_at_once_and_a_stale_expiry_is_not_a_wake() -> None:
    timer = open_timer()
    assert timer is not None

    async def run() -> float:
        await timer.sleep_until(time.monotonic() - 1.0)  # already past
        # Armed, then abandoned (cancelled) after it expired: the expiry stays readable.
        task = asyncio.create_task(timer.sleep_until(time.monotonic() + 0.001))
        await asyncio.sleep(0)
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        time.sleep(0.005)
        deadline = time.monotonic() + 0.05
        await timer.sleep_until(deadline)
        return time.monotonic() - deadline

    try:
        assert asyncio.run(asyncio.wait_for(run(), 5.0)) >= 0.0
    finally:
        timer.close()


def test_the_scheduler_sleeps_on_a_timerfd_with_the_real_clock_only(monkeypatch) -> None:
    opened: list[object] = []
    periods: list[float | None] = []
    real_open = loops.open_timer

    def counting_open(period_s=None):  # noqa: ANN001, ANN202
        t = real_open(period_s)
        opened.append(t)
        periods.append(period_s)
        return t

    monkeypatch.setattr(loops, "open_timer", counting_open)

    async def step(k: int, t: float) -> None:
        pass

    ran: list[int] = []

    async def five(k: int, t: float) -> None:  # five cycles, however late a loaded host wakes
        ran.append(k)
        if len(ran) > 5:
            raise loops.StopRun

    lp = loops.Loop("sensor", 0.01, five)
    asyncio.run(loops.RealtimeScheduler([lp]).run(max_time_s=60.0))  # a hang guard only
    assert len(opened) == 1 and opened[0] is not None and opened[0].fd == -1  # closed after
    assert periods == [0.01]  # periodic on the loop's period
    assert lp.stats.cycles == 5 and min(lp.stats.lateness_ms) >= 0.0
    opened.clear()
    now = [0.0]

    def fake_clock() -> float:
        now[0] += 0.004
        return now[0]

    asyncio.run(loops.RealtimeScheduler([loops.Loop("x", 0.01, step)], clock=fake_clock).run(0.05))
    assert opened == []


def test_the_timerfd_is_watched_once_across_sleeps_and_no_longer_after_close() -> None:
    timer = open_timer()
    assert timer is not None

    async def run() -> tuple[int, bool]:
        loop = asyncio.get_running_loop()
        added = []
        add_reader = loop.add_reader

        def counting(fd, cb, *args):  # noqa: ANN001, ANN202
            added.append(fd)
            return add_reader(fd, cb, *args)

        loop.add_reader = counting  # type: ignore[method-assign]
        fd = timer.fd
        for _ in range(5):
            await timer.sleep_until(time.monotonic() + 0.002)
        timer.close()
        return len(added), loop.remove_reader(fd)  # False: close() had removed it

    n_added, still_watched = asyncio.run(run())
    assert n_added == 1 and not still_watched


def test_a_periodic_timer_is_armed_once_per_schedule_and_never_wakes_early() -> None:
    period = 0.004
    timer = open_timer(period)
    assert timer is not None
    arms: list[tuple[int, int, int]] = []
    settime = timer._settime

    def counting(sec: int, nsec: int, interval_ns: int) -> None:
        arms.append((sec, nsec, interval_ns))
        settime(sec, nsec, interval_ns)

    timer._settime = counting  # type: ignore[method-assign]

    async def run() -> list[float]:
        early = []
        for t0 in (time.monotonic() + 0.001, time.monotonic() + 0.1237):  # two schedules
            for k in range(15):
                deadline = t0 + k * period
                await timer.sleep_until(deadline)
                early.append(deadline - time.monotonic())
        return early

    try:
        early = asyncio.run(asyncio.wait_for(run(), 5.0))
    finally:
        timer.close()
    assert max(early) <= 0.0
    assert all(a[2] == 4_000_000 for a in arms)
    # Once per schedule; a busy host may wake a sleep a whole period late, and the expiries
    # it slept through are then counted, and the next sleep armed again: at most one arm
    # more for each such wake.
    late = sum(-e >= period for e in early)
    assert 2 <= len(arms) <= 2 + late


def test_a_periodic_timer_that_fires_with_nobody_asleep_stops_and_rearms() -> None:
    period = 0.003
    timer = open_timer(period)
    assert timer is not None

    async def run() -> tuple[bool, bool, float]:
        t0 = time.monotonic() + 0.002
        await timer.sleep_until(t0)
        # A step longer than two periods: the expiries at t0 + T and t0 + 2T find nobody.
        time.sleep(2.5 * period)
        await asyncio.sleep(0.001)  # the loop reads them (and stops the timer)
        stopped = timer._next_ns is None
        time.sleep(3 * period)  # a periodic timer still armed would have expired again
        quiet = select.select([timer.fd], [], [], 0)[0] == []
        deadline = time.monotonic() + 0.02
        await timer.sleep_until(deadline)  # armed again, not ended by a stale expiry
        return stopped, quiet, time.monotonic() - deadline

    try:
        stopped, quiet, late = asyncio.run(asyncio.wait_for(run(), 5.0))
    finally:
        timer.close()
    assert stopped and quiet and late >= 0.0
