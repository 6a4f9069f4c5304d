"""rover_hil/early_signals.py: held() lets an import finish before a signal is raised."""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Iterator

import pytest

from rover_hil import cli, early_signals


@pytest.fixture
def ours() -> Iterator[None]:
    """early_signals' handler for SIGINT/SIGTERM, pytest's back afterwards."""
    before = {s: signal.getsignal(s) for s in early_signals.SIGNALS}
    early_signals.install()
    try:
        yield
    finally:
        early_signals.take()
        for s, h in before.items():
            signal.signal(s, h)


def test_a_signal_inside_held_is_raised_when_the_block_ends(ours) -> None:
    finished = False
    with pytest.raises(early_signals.Interrupted) as e:
        with early_signals.held():
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(1000):  # Python runs the handler between bytecodes: give it some
                pass
            finished = True
    assert finished and e.value.signal == "SIGTERM" and e.value.exit_code == 143
    assert early_signals.take() == [] and not early_signals._deferred


def test_inside_deferred_held_leaves_the_signal_to_the_outer_owner(ours) -> None:
    with early_signals.deferred():
        with early_signals.held():
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):
                pass
        assert early_signals._deferred  # still the outer block's
    assert early_signals.take() == ["SIGINT"]


def test_held_off_the_main_thread_changes_nothing(ours) -> None:
    seen: list[bool] = []

    def worker() -> None:
        with early_signals.held():
            seen.append(early_signals._deferred)

    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert seen == [False]


def test_a_signal_during_the_commands_imports_waits_for_them(ours, monkeypatch, capsys) -> None:
    """The commands' modules (numpy, PyYAML's C parser, ...) are imported by build_parser:
    a signal there lets it finish, then is one line and 130."""
    real = cli.build_parser
    done: list[bool] = []

    def interrupted_build():
        os.kill(os.getpid(), signal.SIGINT)
        parser = real()
        done.append(True)
        return parser

    monkeypatch.setattr(cli, "build_parser", interrupted_build)
    assert cli.main(["drive", "--help"]) == 130
    assert done == [True]
    assert capsys.readouterr().err.strip() == "rover-hil: interrupted by SIGINT"
