"""Wake an asyncio task at an absolute time.monotonic() deadline to the kernel's timer
resolution, through a Linux timerfd watched by the event loop.

asyncio.sleep wakes up to a whole millisecond late: the loop's epoll timeout is in whole
ms, rounded up; a timerfd wakes at the kernel timer's resolution, as a bare thread in
time.sleep does (the figures: docs/PERFORMANCE.md, "Changes", item 8).
`DeadlineTimer.sleep_until` is the sleep of rover_hil.runtime.loops.Deadlines; where timerfd
is missing (not Linux) `open_timer` returns None and Deadlines keeps asyncio.sleep.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import ctypes.util
import os
import sys

CLOCK_MONOTONIC = 1  # the clock time.monotonic() reads on Linux
TFD_TIMER_ABSTIME = 1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


def _libc() -> ctypes.CDLL | None:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.timerfd_create  # noqa: B018 - AttributeError where it does not exist
        libc.timerfd_settime  # noqa: B018
    except (OSError, AttributeError):
        return None
    return libc


class DeadlineTimer:
    """One timerfd, armed for one deadline at a time (one per loop). With `period_s` it is a
    periodic timer: armed for a deadline, it goes on expiring every period after it, and a
    sleep until one of those expiries arms nothing (a loop's deadlines t0 + k T): the
    timerfd_settime call of every cycle was about 50 us of a real-time cycle's CPU on this
    VM (docs/PERFORMANCE.md, "Round 6: the 50 Hz cycle's Python in real time")."""

    def __init__(self, libc: ctypes.CDLL, period_s: float | None = None) -> None:
        self._libc = libc
        self._period_ns = round(period_s * 1e9) if period_s else 0
        self._next_ns: int | None = None  # the periodic timer's next expiry [ns], if armed
        fd = libc.timerfd_create(CLOCK_MONOTONIC, os.O_NONBLOCK | os.O_CLOEXEC)
        if fd < 0:
            err = ctypes.get_errno()
            raise OSError(err, f"timerfd_create: {os.strerror(err)}")
        self.fd = fd
        self._loop: asyncio.AbstractEventLoop | None = None  # the loop watching fd
        self._fut: asyncio.Future[None] | None = None  # the sleep in progress

    def _arm(self, deadline_s: float) -> None:
        if self._period_ns:
            deadline_ns = round(deadline_s * 1e9)
            # t0 + k T in float seconds is within a nanosecond of the timer's own sum in ns
            if self._next_ns is not None and abs(deadline_ns - self._next_ns) <= 1000:
                return  # armed already: it expires there by itself
            self._next_ns = deadline_ns
        sec = int(deadline_s)
        nsec = max(1, int(round((deadline_s - sec) * 1e9)))  # all zero would disarm it
        if nsec >= 1_000_000_000:
            sec, nsec = sec + 1, nsec - 1_000_000_000
        self._settime(sec, nsec, self._period_ns)

    def _settime(self, sec: int, nsec: int, interval_ns: int) -> None:
        """Arm at sec:nsec (absolute; all zero disarms), every interval_ns after (0: once)."""
        interval = _Timespec(*divmod(interval_ns, 1_000_000_000))
        spec = _Itimerspec(interval, _Timespec(sec, nsec))
        if self._libc.timerfd_settime(self.fd, TFD_TIMER_ABSTIME, ctypes.byref(spec), None):
            err = ctypes.get_errno()
            raise OSError(err, f"timerfd_settime: {os.strerror(err)}")

    def _drain(self) -> bool:
        try:
            count = os.read(self.fd, 8)  # the expiration count; reading clears readiness
        except BlockingIOError:
            return False
        if self._next_ns is not None:
            self._next_ns += int.from_bytes(count, sys.byteorder) * self._period_ns
        return True

    async def sleep_until(self, deadline_s: float) -> None:
        """Return at or after `deadline_s` on time.monotonic()'s clock (a deadline already
        past returns at once)."""
        loop = asyncio.get_running_loop()
        fut = loop.create_future()
        if self._loop is not loop:
            # Watched from the first sleep to close(), not added and removed per sleep: two
            # epoll_ctl calls and a selector key fewer per cycle (docs/PERFORMANCE.md,
            # "Round 3: the bridge's CPU in real time").
            self._unwatch()
            loop.add_reader(self.fd, self._fired)
            self._loop = loop
        # Arming clears any expiry left from a cancelled wait (timerfd_settime(2)): it cannot
        # end this sleep early. A periodic timer not armed again has expired only at deadlines
        # already past (drained or still to be read), none of them after this one's.
        self._arm(deadline_s)
        self._fut = fut
        try:
            await fut
        finally:
            self._fut = None

    def _fired(self) -> None:
        fut = self._fut
        if not self._drain():
            return
        if fut is not None and not fut.done():
            fut.set_result(None)
        elif self._next_ns is not None:
            # Nobody sleeps (a step longer than a period, a wait cancelled, a pause between
            # schedules): stop the periodic timer rather than wake the loop every period;
            # the next sleep arms it again.
            self._next_ns = None
            self._settime(0, 0, 0)

    def _unwatch(self) -> None:
        if self._loop is not None:
            with contextlib.suppress(RuntimeError):  # that loop is closed: nothing watches
                self._loop.remove_reader(self.fd)
            self._loop = None

    def close(self) -> None:
        if self.fd >= 0:
            self._unwatch()
            os.close(self.fd)
            self.fd = -1


def open_timer(period_s: float | None = None) -> DeadlineTimer | None:
    """A DeadlineTimer (periodic with `period_s`), or None where the OS has no timerfd."""
    libc = _libc()
    if libc is None:
        return None
    try:
        return DeadlineTimer(libc, period_s)
    except OSError:
        return None
