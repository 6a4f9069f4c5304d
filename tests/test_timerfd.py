"""The real-time scheduler's timerfd sleep: never early, a past deadline returns at once, a
stale expiry does not end the next sleep early, and the scheduler uses it on the real clock."""

from __future__ import annotations

import asyncio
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
    real_open = loops.open_timer

    def counting_open():
        t = real_open()
        opened.append(t)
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
