"""rover-hil turns off OpenCV's thread-pool spin and OpenBLAS's before any command imports them
(rover_hil/cli.py); a user's own setting is kept."""

from __future__ import annotations

import os
import subprocess
import sys

VARS = ("OPENCV_THREAD_POOL_ACTIVE_WAIT_WORKER", "OPENCV_THREAD_POOL_ACTIVE_WAIT_MAIN")
# What the command's module leaves in the environment, and whether OpenCV was loaded before it.
PROBE = (
    "import os, sys; import rover_hil.cli; "
    f"print('cv2' in sys.modules, *(os.environ.get(v) for v in {VARS!r}))"
)


def _probe(**env: str) -> list[str]:
    base = {k: v for k, v in os.environ.items() if k not in VARS}
    out = subprocess.run(
        [sys.executable, "-c", PROBE], env={**base, **env}, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    return out.stdout.split()


def test_the_pool_does_not_spin_unless_the_user_says_so() -> None:
    assert _probe() == ["False", "0", "0"]  # set before OpenCV is loaded, which reads it once
    assert _probe(OPENCV_THREAD_POOL_ACTIVE_WAIT_WORKER="500") == ["False", "500", "0"]


def test_openblas_does_not_spin_unless_the_user_says_so() -> None:
    """OpenBLAS (numpy's, OpenCV's) reads its thread time-out once, when it is loaded: set
    before numpy is imported; the user's own value is kept."""
    probe = (
        "import os, sys; import rover_hil.cli; "
        "print('numpy' in sys.modules, os.environ.get('OPENBLAS_THREAD_TIMEOUT'))"
    )
    base = {k: v for k, v in os.environ.items() if k != "OPENBLAS_THREAD_TIMEOUT"}

    def run(**env: str) -> list[str]:
        out = subprocess.run(
            [sys.executable, "-c", probe], env={**base, **env}, capture_output=True, text=True
        )
        assert out.returncode == 0, out.stderr
        return out.stdout.split()

    assert run() == ["False", "4"]
    assert run(OPENBLAS_THREAD_TIMEOUT="28") == ["False", "28"]
