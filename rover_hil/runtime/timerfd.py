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
    """One timerfd, armed for one deadline at a time (one per loop)."""

    def __init__(self, libc: ctypes.CDLL) -> None:
        self._libc = libc
        fd = libc.timerfd_create(CLOCK_MONOTONIC, os.O_NONBLOCK | os.O_CLOEXEC)
        if fd < 0:
            err = ctypes.get_errno()
            raise OSError(err, f"timerfd_create: {os.strerror(err)}")
        self.fd = fd
        self._loop: asyncio.AbstractEventLoop | None = None  # the loop watching fd
        self._fut: asyncio.Future[None] | None = None  # the sleep in progress

    def _arm(self, deadline_s: float) -> None:
        sec = int(deadline_s)
        nsec = max(1, int(round((deadline_s - sec) * 1e9)))  # all zero would disarm it
        if nsec >= 1_000_000_000:
            sec, nsec = sec + 1, nsec - 1_000_000_000
        spec = _Itimerspec(_Timespec(0, 0), _Timespec(sec, nsec))
        if self._libc.timerfd_settime(self.fd, TFD_TIMER_ABSTIME, ctypes.byref(spec), None):
            err = ctypes.get_errno()
            raise OSError(err, f"timerfd_settime: {os.strerror(err)}")

    def _drain(self) -> bool:
        try:
            os.read(self.fd, 8)  # the expiration count; reading clears readiness
        except BlockingIOError:
            return False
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
        # end this sleep early.
        self._arm(deadline_s)
        self._fut = fut
        try:
            await fut
        finally:
            self._fut = None

    def _fired(self) -> None:
        fut = self._fut
        if self._drain() and fut is not None and not fut.done():
            fut.set_result(None)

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


def open_timer() -> DeadlineTimer | None:
    """A DeadlineTimer, or None where the OS has no timerfd."""
    libc = _libc()
    if libc is None:
        return None
    try:
        return DeadlineTimer(libc)
    except OSError:
        return None
