"""Schedulers: absolute deadlines, ordering, overrun skipping, statistics."""

from __future__ import annotations

import asyncio

import pytest

from rover_hil.runtime.loops import LockstepScheduler, Loop, RealtimeScheduler, StopRun


def test_lockstep_runs_loops_in_deadline_order_faster_first() -> None:
    trace: list[tuple[str, int, float]] = []

    def step(name: str, stop_at: float | None = None):
        async def f(k: int, t: float) -> None:
            trace.append((name, k, round(t, 9)))
            if stop_at is not None and t >= stop_at:
                raise StopRun

        return f

    sensor = Loop("sensor", 0.02, step("sensor", stop_at=0.42))
    control = Loop("control", 0.2, step("control"))
    asyncio.run(LockstepScheduler([control, sensor]).run())
    # At t = 0, 0.2, 0.4 the sensor cycle runs before the control cycle.
    assert trace[0] == ("sensor", 0, 0.0) and trace[1] == ("control", 0, 0.0)
    i = trace.index(("control", 1, 0.2))
    assert trace[i - 1] == ("sensor", 10, 0.2)
    assert sum(1 for n, *_ in trace if n == "sensor") == 22
    assert sensor.stats.cycles == 21  # the stopping cycle raised before it was recorded
    assert control.stats.cycles == 3


def test_realtime_skips_missed_deadlines_instead_of_bursting() -> None:
    calls: list[int] = []

    # The first cycle that runs blocks past two more deadlines of a 20 ms loop; the second
    # ends the run. Not a fixed cycle index or run time: a loaded host starts the loop some
    # deadlines late (a cycle 2 that never ran, in a suite beside another).
    async def slow(k: int, t: float) -> None:
        calls.append(k)
        if len(calls) == 1:
            await asyncio.sleep(0.055)
        else:
            raise StopRun

    loop = Loop("sensor", 0.02, slow)
    asyncio.run(RealtimeScheduler([loop]).run(max_time_s=60.0))  # a hang guard only
    assert loop.stats.overruns >= 2
    # The missed cycles were skipped, not run late one after another.
    assert len(calls) == 2 and calls[1] >= calls[0] + 3, calls
    s = loop.stats.summary()
    assert s["period_ms"] == pytest.approx(20.0)
    assert s["lateness_ms"]["p50"] is not None and s["lateness_ms"]["p50"] >= 0.0


def test_realtime_propagates_step_errors() -> None:
    async def bad(k: int, t: float) -> None:
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        asyncio.run(RealtimeScheduler([Loop("x", 0.01, bad)]).run(max_time_s=1.0))


def test_a_skip_of_several_deadlines_is_seen_as_that_many_in_a_row(monkeypatch) -> None:
    """The supervisor looks between cycles, when the run of misses has already ended: the
    peak since its last look must still show it. On an injected clock that only sleeping
    advances (on the wall clock a host stall near the end made the run end mid-miss)."""
    now = [0.0]
    real_sleep = asyncio.sleep

    async def fake_sleep(delay: float, *args: object) -> None:
        now[0] += max(delay, 1e-9)  # sleep(0) too moves time on: the spin-wait ends
        await real_sleep(0)

    monkeypatch.setattr(asyncio, "sleep", fake_sleep)

    async def stall(k: int, t: float) -> None:
        if k == 1:
            await asyncio.sleep(0.095)  # past four more deadlines of a 20 ms loop

    loop = Loop("control", 0.02, stall)
    asyncio.run(RealtimeScheduler([loop], clock=lambda: now[0]).run(max_time_s=0.2))
    assert loop.stats.overruns == 4  # deadlines 0.04 .. 0.10 s, skipped, not bursted
    assert loop.stats.times_s == pytest.approx([0.0, 0.02, 0.12, 0.14, 0.16, 0.18, 0.2])
    assert loop.stats.consecutive_overruns == 0  # over by the end
    assert loop.stats.take_peak() == 4
    assert loop.stats.take_peak() == 0  # taken


def test_a_host_whose_wakes_are_always_a_period_late_still_runs_the_loop(monkeypatch) -> None:
    """Seen in an overloaded VM: every timer wake came a period or more late, so a rule that
    only ever skipped to the next future deadline never ran the sensor loop (nor the
    supervisor inside it). After one skip a late wake runs the loop, for its latest deadline."""
    now = [0.0]
    real_sleep = asyncio.sleep

    async def late_sleep(delay: float, *args: object) -> None:
        now[0] += max(delay, 0.0) + (0.03 if delay > 0 else 1e-9)  # 1.5 periods late
        await real_sleep(0)

    monkeypatch.setattr(asyncio, "sleep", late_sleep)
    ran: list[float] = []

    async def step(k: int, t: float) -> None:
        ran.append(t)

    loop = Loop("sensor", 0.02, step)
    asyncio.run(RealtimeScheduler([loop], clock=lambda: now[0]).run(max_time_s=1.0))
    assert len(ran) >= 10  # every second wake at the least
    assert loop.stats.overruns >= 20
    assert all(0.0 <= lat < 20.0 for lat in loop.stats.lateness_ms)  # less than a period late
    assert ran == sorted(ran) and all(t <= 1.0 for t in ran)
