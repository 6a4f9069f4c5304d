"""asyncio tasks waiting for what a driver's thread delivers (a camera frame, a serial
sample, every node's answer to a SYNC): the one mechanism of every driver.

The driver's thread changes its state under its own lock, then calls wake_all(); each
waiting task runs its check again under that lock (call_soon_threadsafe, so nothing blocks
the event loop and no state is read outside the lock).
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections.abc import Callable
from typing import Any

KEEP_WAITING: Any = object()  # what a check returns while the awaited thing has not come


class ThreadWaiters:
    """The asyncio futures waiting on one driver's state, guarded by that driver's lock."""

    def __init__(self, lock: threading.Lock) -> None:
        self._lock = lock
        self._waiters: list[tuple[asyncio.AbstractEventLoop, asyncio.Future[None]]] = []

    async def wait(self, check: Callable[[], Any], timeout_s: float) -> Any:
        """What check() returns (called under the lock) once it is not KEEP_WAITING; at the
        timeout its last answer, None if that is still KEEP_WAITING. check() may raise."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            with self._lock:
                result = check()
                if result is not KEEP_WAITING:
                    return result
                entry = (loop, loop.create_future())
                self._waiters.append(entry)
            fut = entry[1]
            # The timeout resolves the same future a wake does: awaiting it bare is
            # cancel-safe (a cancel that comes as it completes still raises here), and costs
            # one timer handle, not asyncio.wait's second future and callbacks per wait
            # (docs/PERFORMANCE.md, "Round 3: the bridge's CPU in real time").
            timer = loop.call_at(deadline, _resolve, fut) if deadline > loop.time() else None
            try:
                if timer is not None:
                    await fut
            finally:
                if timer is not None:
                    timer.cancel()
                with self._lock:
                    with contextlib.suppress(ValueError):
                        self._waiters.remove(entry)
            if loop.time() >= deadline:
                with self._lock:
                    result = check()
                return None if result is KEEP_WAITING else result

    def wake_all(self) -> None:
        """Every waiter checks again. From any thread, not holding the lock."""
        with self._lock:
            waiters, self._waiters = self._waiters, []
        if not waiters:
            return
        try:
            here = asyncio.get_running_loop()
        except RuntimeError:
            here = None
        for loop, fut in waiters:
            if loop is here:  # woken from the loop's own thread (in-sender CAN dispatch)
                loop.call_soon(_resolve, fut)  # no self-pipe write, no selector wake-up
                continue
            with contextlib.suppress(RuntimeError):  # that loop is closed: nobody waits
                loop.call_soon_threadsafe(_resolve, fut)


def _resolve(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)
