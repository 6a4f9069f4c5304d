"""The camera's render process (firmware_sim/camera_worker.py): the same frames as a render
in this process, errors reported, and no process left behind however its parent ends."""

from __future__ import annotations

import dataclasses
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from firmware_sim.camera import CameraSim
from firmware_sim.camera_worker import RendererProcess
from firmware_sim.field import draw_camera_errors
from rover_hil.config import load

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def cfg():  # type: ignore[no-untyped-def]
    return load()


def _conditions(x: float, y: float) -> tuple[float, float]:
    """A field's contrast and height error that vary along the path (as FieldRig's do)."""
    return 1.0 + 0.3 * math.sin(7 * x), 0.002 * math.cos(5 * y)


@pytest.mark.parametrize("profile", ["ideal", "field"])
def test_frames_are_the_bytes_of_a_render_in_this_process(cfg, profile: str) -> None:  # type: ignore[no-untyped-def]
    """Moving, turning (motion blur, tile rebuilds), a low-texture spell, two frames in one
    step: every frame, its time and seq equal to CameraSim's in-process render."""
    errors, cond = (
        (draw_camera_errors(cfg, 3)[0], _conditions) if profile == "field" else (None, None)
    )
    args = (cfg.sensors.camera, cfg.sim.camera)
    kw = {"errors": errors, "conditions": cond, "start_pose": (0.01, -0.02, 0.1)}
    here = CameraSim(*args, **kw)  # type: ignore[arg-type]
    worker = RendererProcess()
    there = CameraSim(*args, worker=worker, **kw)  # type: ignore[arg-type]
    try:
        there.ready()
        n = 0
        t = 0.0
        for i in range(90):
            t += 0.07 if i == 40 else 0.02  # 70 ms: two frames fall in that step
            x, y, yaw = 0.15 * t, 0.02 * t, 0.1 + 0.4 * t
            for cam in (here, there):
                cam.set_low_texture(30 <= i < 45)
            a = here.step(t, x, y, yaw, 0.15, 0.02, 0.4)
            b = there.step(t, x, y, yaw, 0.15, 0.02, 0.4)
            assert [(ts, s) for _, ts, s in a] == [(ts, s) for _, ts, s in b]
            for (ia, _, s), (ib, _, _) in zip(a, b, strict=True):
                assert ia.dtype == ib.dtype and np.array_equal(ia, ib), s
                n += 1
        assert n == here.seq == there.seq > 50
    finally:
        here.close()
        there.close()
    assert worker._proc.poll() == 0  # ended by the closed socket, not killed


def test_a_failure_in_the_process_is_raised_here(cfg) -> None:  # type: ignore[no-untyped-def]
    bad = dataclasses.replace(cfg.sim.camera, fine_weight=0, medium_weight=0, coarse_weight=0)
    worker = RendererProcess()
    try:
        CameraSim(cfg.sensors.camera, bad, worker=worker, start_pose=(0.0, 0.0, 0.0))
        with pytest.raises(RuntimeError, match="at least one of fine/medium/coarse_weight"):
            worker.ready()
    finally:
        worker.close()


_PARENT = textwrap.dedent(
    """
    import sys, time
    from firmware_sim.camera import CameraSim
    from firmware_sim.camera_worker import RendererProcess
    from rover_hil.config import load
    cfg = load()
    worker = RendererProcess()
    cam = CameraSim(cfg.sensors.camera, cfg.sim.camera, worker=worker, start_pose=(0, 0, 0))
    cam.ready()
    cam.step(0.0, 0.0, 0.0, 0.0)
    print(worker.pid, flush=True)
    time.sleep(60)
    """
)


def _gone(pid: int) -> bool:
    """Exited: no such process, or a zombie its new parent has not reaped yet."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


@pytest.mark.parametrize("how", ["SIGKILL", "SIGTERM", "SIGINT to the process group"])
def test_the_process_ends_with_its_parent(how: str) -> None:
    parent = subprocess.Popen(
        [sys.executable, "-c", _PARENT],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,  # its own process group, as a terminal's job is
    )
    try:
        line = parent.stdout.readline()  # type: ignore[union-attr]
        assert line, parent.stderr.read().decode()  # type: ignore[union-attr]
        child = int(line)
        assert not _gone(child)
        if how == "SIGINT to the process group":
            os.killpg(parent.pid, signal.SIGINT)  # Ctrl-C: both processes get it
        else:
            parent.send_signal(getattr(signal, how))
        parent.wait(timeout=30)
        deadline = time.monotonic() + 30
        while not _gone(child) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert _gone(child), f"render process {child} outlived its parent ({how})"
        err = parent.stderr.read().decode()  # type: ignore[union-attr]
        # The render process ignores the Ctrl-C: only the parent's KeyboardInterrupt is told.
        assert err.count("Traceback") <= (1 if how.startswith("SIGINT") else 0), err
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
