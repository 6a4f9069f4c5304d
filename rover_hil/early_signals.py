"""SIGINT and SIGTERM from the first line of our code on, so that none is lost.

Python turns SIGINT into KeyboardInterrupt wherever the program happens to be (a traceback
from inside an import, if it comes early) and lets SIGTERM kill it outright. rover-hil
installs `_handler` as the first thing its CLI module does, recording only, and `release()`
in main() raises what came meanwhile where the CLI turns it into one line (exit 128 + signal
number). From then on a signal raises at once, except inside `deferred()`, where code that
must finish what it started (a drive from the creation of its run directory on: the motors
must be stopped and every file finalised) only records it; the drive hands what was
recorded to its supervisor, which stops the run at the next sensor cycle. asyncio's own
handlers take over while the loops run.

Imports of C extensions (numpy, PyYAML's Cython parser, OpenCV, matplotlib's) run inside
`held()`: a signal is raised when the import has finished, not inside it. An exception
raised in the middle of an extension's initialisation can leave it half made, and a crash
later (a Cython module whose init failed: cython/cython#1812); one drive interrupted 0.3 s
into its start-up, beside a second test suite, died of SIGSEGV with nothing on stderr.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

SIGNALS = (signal.SIGINT, signal.SIGTERM)

_pending: list[str] = []  # received while recording only, not yet taken
_deferred = False


class Interrupted(KeyboardInterrupt):
    """A signal outside deferred(): `signal` names it (SIGINT, SIGTERM)."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.signal = name

    @property
    def exit_code(self) -> int:
        return 128 + int(signal.Signals[self.signal])


def _handler(signum: int, frame: Any) -> None:
    name = signal.Signals(signum).name
    if not _deferred:
        raise Interrupted(name)
    _pending.append(name)


def install(*, record_only: bool = False) -> None:
    """Our handler for SIGINT and SIGTERM (again after asyncio gave its own back);
    `record_only` until release()."""
    global _deferred
    if record_only:
        _deferred = True
    for sig in SIGNALS:
        try:
            signal.signal(sig, _handler)
        except ValueError:  # not the main thread (tests calling main() from a thread)
            return


def release() -> None:
    """End record_only: a signal recorded meanwhile is raised now (Interrupted)."""
    global _deferred
    _deferred = False
    got = take()
    if got:
        raise Interrupted(got[-1])


def take() -> list[str]:
    """The signals recorded and not yet taken, in order; they are the caller's now."""
    got = list(_pending)
    del _pending[: len(got)]
    return got


@contextmanager
def deferred() -> Iterator[None]:
    """Signals are recorded, not raised, while the block runs."""
    global _deferred
    was, _deferred = _deferred, True
    try:
        yield
    finally:
        _deferred = was


@contextmanager
def held() -> Iterator[None]:
    """As deferred(), then a signal recorded meanwhile is raised (Interrupted) as the block
    ends, unless an outer deferred() block keeps it for its owner. For imports, on the main
    thread only (the one signals reach): elsewhere the block just runs."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    was = _deferred
    with deferred():
        yield
    if not was:
        got = take()
        if got:
            raise Interrupted(got[-1])
