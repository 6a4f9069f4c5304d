"""The VM job: the hardware path with real kernel parts, inside the VM of tools/vcan-vm (job
script: tools/vcan_session.sh). `firmware-sim --bus vcan` runs as its own process on
SocketCAN vcan0 with pty serial lines; `rover-hil bench --bus vcan` and a short
`rover-hil drive --realtime` (without --json: it prints its table) talk to it through
python-can's socketcan interface, the drive through the hardware builder exactly as on the
rover, its camera a real V4L2 device of the guest kernel's vivid driver.

One VM run per module, judged by the tests below; in `make test-full` (and `make test-vcan`). SKIPPED with the one-line reason of
`tools/vcan-vm --check` when the VM cannot boot here (pytest -ra lists it); the camera test
skips, saying why, when vivid cannot be loaded.

Every wall-clock limit of the job derives from one measured guest speed factor F
(tools/guest_speed.py): the host's workload time is measured here just before the VM, the
guest's at the start of the job. The job checks function and protocol, not timing. The only
fixed number is the hang guard before F is known (boot and the measurement itself).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import can
import numpy as np
import pytest
import yaml

ROOT = Path(__file__).resolve().parent.parent
VM = ROOT / "tools" / "vcan-vm"
SESSION = ROOT / "tools" / "vcan_session.sh"
sys.path.insert(0, str(ROOT / "tools"))
import guest_speed  # noqa: E402
from vm_timing import JOB_TIMEOUT_S, VM_LOCK_WAIT_S  # noqa: E402 (tests/ is on sys.path)

DRIVE_S = 5  # the drive's shortest length; longer if the guest is slow then (drive-s)
VIVID = "vivid n_devs=1 node_types=0x1 num_inputs=1 input_types=0x0"  # one webcam capture node
VIDEO = (320, 180, 10.0)  # a size and rate vivid's webcam input offers
# Before F is known nothing can be derived: boot, imports and the workload, at any speed.
HANG_GUARD_S = 1800
# After F is known: the job's wall time (the bench's motion holds, the drive's duration)
# plus its CPU work, which takes F times its native time.
JOB_WALL_S, JOB_NATIVE_CPU_S = 120.0, 25.0
SYNC_ID = 0x080

# make test-full: minutes of TCG emulation beside the fast suite, which checks the same
# hardware builder over the host's own bus (tests/test_can_local.py: firmware-sim as a
# second process, ptys, the camera socket, VO).
pytestmark = [
    pytest.mark.vcan,
    pytest.mark.full,
    pytest.mark.timeout(VM_LOCK_WAIT_S + HANG_GUARD_S + 3600),
]


def _tail(path: Path, n: int = 15) -> str:
    if not path.exists():
        return f"--- {path.name}: (missing)"
    lines = path.read_text(errors="replace").splitlines()[-n:]
    return f"--- {path.name} (last {len(lines)} lines)\n" + "\n".join(lines)


def _diagnostics(out: Path) -> str:
    names = ["factor.txt", "sim.out", "sim.err", "bench.err", "camera.err", "drive.out"]
    parts = [_tail(out / n, 40) for n in [*names, "drive.err", "times.txt", "can-stats.txt"]]
    bench = out / "bench.json"
    if bench.exists() and bench.stat().st_size:
        try:
            rep = json.loads(bench.read_text())
            parts.append(f"--- bench failed: {rep.get('failed')}")
            for t in rep.get("tests", []):
                if t["status"] == "fail":
                    parts.append(f"    {t['name']}: {t['detail']}")
        except json.JSONDecodeError:
            parts.append(_tail(bench))
    return "\n".join(parts)


def _times(out: Path) -> dict[str, float]:
    t: dict[str, float] = {}
    for line in (out / "times.txt").read_text().splitlines():
        name, value = line.split()
        t[name] = float(value)
    return t


def sync_intervals(can_log: Path) -> np.ndarray:
    """Intervals [s] between consecutive SYNC frames of a candump log."""
    stamps = [m.timestamp for m in can.LogReader(str(can_log)) if m.arbitration_id == SYNC_ID]
    return np.diff(np.asarray(stamps, dtype=float))


def _stats_ms(x: np.ndarray) -> str:
    ms = x * 1e3
    return (
        f"n {ms.size}, mean {ms.mean():.2f}, p50 {np.percentile(ms, 50):.2f}, "
        f"p99 {np.percentile(ms, 99):.2f}, max {ms.max():.2f}, std {ms.std():.2f} ms"
    )


def run_job(out: Path) -> dict:
    """Boot the VM with the job; kill it if a phase overruns the budget derived from F."""
    from firmware_sim.simulator import build_wheel_tables
    from rover_hil import config
    from rover_hil.lut_cache import default_cache_dir

    # The job's firmware-sim (vcan bus, ideal profile: tools/vcan_session.sh) loads one
    # wheel-force table; the guest sees this machine's cache read-only and would build it at
    # F times the cost (24 s of guest time at F 22), so it is built here first.
    build_wheel_tables(config.load(bus="vcan", overrides=["sim.profile=ideal"]))
    host_s = guest_speed.measure_host()
    env = dict(os.environ, HOST_S=f"{host_s:.6f}", ROVER_HIL_CACHE=str(default_cache_dir()))
    env |= {"VIDEO_WIDTH": str(VIDEO[0]), "VIDEO_HEIGHT": str(VIDEO[1])}
    env["VIDEO_FPS"] = f"{VIDEO[2]:g}"
    cmd = [sys.executable, str(VM), "--timeout", str(JOB_TIMEOUT_S), "--rw", str(out)]
    cmd += ["--module", VIVID, "--script", str(SESSION), "--", str(out), str(DRIVE_S)]
    t0 = time.monotonic()
    p = subprocess.Popen(
        cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
    )  # fmt: skip
    deadline = t0 + VM_LOCK_WAIT_S + HANG_GUARD_S
    factor = None
    overran = ""
    stamps = 0
    while p.poll() is None:
        f = out / "factor.txt"
        if factor is None and f.exists() and f.read_text().strip():
            factor = float(f.read_text())
        # The budget runs from the job's last progress (a phase stamped in times.txt), not
        # from F's measurement: the host's load can grow after F is measured (F 36.6 at the
        # start of one loaded suite, then its bench phase took 339 s), and a phase that still
        # progresses is slow, not hung.
        times = out / "times.txt"
        n = len(times.read_text().splitlines()) if factor is not None and times.exists() else 0
        if factor is not None and n > stamps:
            stamps = n
            deadline = time.monotonic() + JOB_WALL_S + max(1.0, factor) * JOB_NATIVE_CPU_S
        if time.monotonic() > deadline:
            phase = f"F {factor}, no progress after {stamps} phase stamps"
            overran = f"the VM job overran its budget ({'hang guard' if factor is None else phase})"
            os.killpg(p.pid, signal.SIGKILL)
            break
        time.sleep(0.5)
    stdout, stderr = p.communicate()
    return {
        "rc": p.returncode,
        "stdout": stdout,
        "stderr": stderr,
        "wall_s": time.monotonic() - t0,
        "host_s": host_s,
        "factor": factor,
        "overran": overran,
    }


@pytest.fixture(scope="module")
def job(tmp_path_factory: pytest.TempPathFactory) -> dict:
    check = subprocess.run(
        [sys.executable, str(VM), "--check"], capture_output=True, text=True, timeout=60
    )
    if check.returncode != 0:
        pytest.skip((check.stdout + check.stderr).strip() or "vcan-vm --check failed silently")
    out = tmp_path_factory.mktemp("vcan") / "out"
    out.mkdir()
    r = run_job(out)
    r["out"] = out
    assert not r["overran"], r["overran"] + "\n" + _diagnostics(out)
    assert r["rc"] == 0, (
        f"VM job exit {r['rc']}\nstdout: {r['stdout'][-2000:]}\nstderr: {r['stderr'][-2000:]}\n"
        + _diagnostics(out)
    )
    return r


def test_the_limits_of_the_job_are_the_configured_ones_times_the_guest_factor(job) -> None:
    out = job["out"]
    f = float((out / "factor.txt").read_text())
    assert f == job["factor"] and f > 1.0  # the guest is slower: qemu emulates the CPU
    from rover_hil import config

    cfg = config.load(bus="vcan")
    limits = dict(line.split("=", 1) for line in (out / "limits.txt").read_text().split())
    assert set(limits) == set(guest_speed.WALL_CLOCK_LIMITS)
    assert float(limits["drives.heartbeat_timeout_ms"]) == pytest.approx(
        min(65535, cfg.drives.heartbeat_timeout_ms * f), abs=1
    )
    assert float(limits["control.safety.vo_max_dropout_s"]) == pytest.approx(
        cfg.control.safety.vo_max_dropout_s * f, rel=1e-5
    )
    # the drive's, from F just before it: never below the job's (the load may have grown)
    drive = (out / "drive-limits.txt").read_text().split()
    drive_limits = dict(line.split("=", 1) for line in drive)
    assert set(drive_limits) == set(limits)
    assert all(float(drive_limits[k]) >= float(v) for k, v in limits.items())


def test_the_guests_simulator_loads_the_wheel_force_table_the_host_built(job) -> None:
    """run_job builds the table first: firmware-sim in the guest must find it, not build it
    again at the guest's speed (it logs a warning when it cannot write what it built)."""
    err = (job["out"] / "sim.err").read_text()
    assert "wheel-force cache" not in err, _tail(job["out"] / "sim.err")


def test_bench_against_firmware_sim_on_vcan0(job, capsys: pytest.CaptureFixture[str]) -> None:
    out = job["out"]
    assert (out / "bench.rc").read_text().strip() == "0", _diagnostics(out)
    rep = json.loads((out / "bench.json").read_text())
    assert rep["bus"]["interface"] == "socketcan" and rep["bus"]["channel"] == "vcan0"
    assert rep["simulator"] is None  # the far end was firmware-sim, not in-process
    assert rep["passed"] is True and rep["failed"] == [] and rep["skipped"] == []
    assert [n["identity"]["serial"] for n in rep["nodes"]] == list(range(1, 9))
    by = {t["name"]: t for t in rep["tests"]}
    assert by["node 1 velocity step"]["status"] == "pass"
    lines = [f"  bench ({rep['duration_s']:.1f} s, motors {rep['motors']}):"]
    for t in rep["tests"]:
        figs = ", ".join(
            f"{c['name']} {c['value']:.4g}"
            if isinstance(c["value"], float)
            else f"{c['name']} {c['value']}"
            for c in t["checks"]
        )
        lines.append(f"    {t['name']:<26} {t['status']:<5} {figs}")
    s = rep["sync"]
    lines.append(
        f"  bench SYNC (own record): {s['syncs']} SYNCs, interval p50 {s['interval_ms']['p50']} "
        f"ms p99 {s['interval_ms']['p99']} ms, {s['overruns']} deadlines skipped"
    )
    with capsys.disabled():
        print("\n" + "\n".join(lines))


def test_drive_over_the_hardware_builder_prints_its_table(
    job, capsys: pytest.CaptureFixture[str]
) -> None:
    """socketcan vcan0, pty serial lines and (if vivid loaded) a V4L2 camera: it starts,
    drives to its duration, stops cleanly and prints the table, not JSON."""
    out = job["out"]
    assert (out / "drive.rc").read_text().strip() == "0", _diagnostics(out)
    assert (out / "sim.rc").read_text().strip() == "0", _diagnostics(out)
    table = (out / "drive.out").read_text()
    lines = table.splitlines()
    assert lines[0].startswith("mode feedback, path straight 1 m, slope not known, ")
    assert lines[0].endswith("exit: duration"), table
    assert any(line.startswith("estimate ") for line in lines), table
    assert f"run directory: {out / 'run'}" in lines
    assert lines[-1].startswith("run ended (duration, exit code 0)"), table
    summary = json.loads((out / "run" / "summary.json").read_text())
    assert summary["exit_reason"] == "duration", summary.get("exit_detail")
    assert summary["clock"] == "wall" and summary["ground_truth"] is False
    assert summary["simulator"] is None and summary["slope_deg"] is None
    assert summary["serial"]["gyro"]["frames"] > 0
    assert summary["serial"]["inclinometer"]["frames"] > 0
    cfg = yaml.safe_load((out / "run" / "config.yaml").read_text())
    assert cfg["bus"] == {
        "name": "vcan0",
        "interface": "socketcan",
        "channel": "vcan0",
        "bitrate": 1000000,
        "sim_link_dir": None,
        "heartbeat_timeout_ms": None,
    }
    if (out / "camera.json").exists():
        # The vivid camera was the drive's: its frames reached VO (colour bars: no texture
        # to track, so VO rejects them and dead reckoning carries the estimate).
        assert cfg["sensors"]["camera"]["device"].startswith("/dev/video")
        assert summary["vo"]["frames"] > 0 and summary["vo"]["bad_frames"] == 0
    # Function, not timing: at F 30-60 a sensor cycle takes seconds of guest time, so a
    # few SYNCs are what the drive gets; each was answered (fresh feedback).
    iv = sync_intervals(out / "run" / "can.log")
    assert iv.size >= 2 and np.all(iv > 0)
    assert summary["loops"]["sensor"]["cycles"] >= 2
    assert not any(e["kind"] == "feedback_missing" for e in summary["events"])
    times = _times(out)
    with capsys.disabled():
        print(
            f"\n  guest speed factor F {job['factor']:.1f} (host workload {job['host_s'] * 1e3:.1f} ms)"
            f"; VM wall {job['wall_s']:.1f} s; guest uptime at job start {times['start']:.1f} s; "
            f"firmware-sim ready after {times['sim_ready'] - times['speed']:.1f} s, bench "
            f"{times['bench_done'] - times['sim_ready']:.1f} s, drive "
            f"({(out / 'drive_s.txt').read_text().strip()} s) "
            f"{times['drive_done'] - times['camera_done']:.1f} s"
            f"\n  drive SYNC on vcan0 (can.log), interval: {_stats_ms(iv)}"
            f"\n  drive VO: {json.dumps(summary['vo'])}"
            f"\n  drive table:\n    " + "\n    ".join(lines)
        )


def test_vivid_v4l2_camera_through_opencv(job, capsys: pytest.CaptureFixture[str]) -> None:
    """A real V4L2 device (the guest kernel's vivid driver) opened by V4L2Camera through
    OpenCV's V4L2 backend: frame size, rate and monotonic driver timestamps."""
    out = job["out"]
    skip = out / "camera.skip"
    if skip.exists():
        pytest.skip(skip.read_text().strip())
    assert (out / "camera.rc").read_text().strip() == "0", _tail(out / "camera.json")
    cam = json.loads((out / "camera.json").read_text())
    w, h, fps = VIDEO
    assert cam["shapes"] == [str([h, w])] and cam["grab_failures"] == 0
    assert cam["frames"] >= 30 and cam["timestamps_monotonic"] is True
    # The driver's own clock shows the configured rate (a slow reader skips whole frames,
    # so the median interval is one frame period).
    assert cam["interval_ms"]["p50"] == pytest.approx(1000 / fps, rel=0.15)
    # No frame twice. (Not "> half a period": vivid stamps from a guest kernel thread, which
    # a loaded host delays and which then catches up: 42.5 ms was seen at 10 frames/s.)
    assert cam["interval_ms"]["min"] > 0
    # The stamps are on this machine's CLOCK_MONOTONIC: vivid stamps a frame with the end
    # of its exposure, up to one period ahead of its delivery, never further.
    f = job["factor"]
    assert cam["age_ms"]["min"] > -1.5 * 1000 / fps
    assert cam["age_ms"]["max"] < guest_speed.JOB_LIMITS_S["camera_s"] * f * 1e3
    with capsys.disabled():
        print(
            f"\n  vivid {cam['device']}: {cam['frames']} frames {cam['shapes'][0]}, driver "
            f"interval p50 {cam['interval_ms']['p50']} ms (min {cam['interval_ms']['min']}, max "
            f"{cam['interval_ms']['max']}), periods per interval {cam['periods_per_interval']}, "
            f"age {cam['age_ms']}, open {cam['open_s']} s"
        )


# --------------------------------------------------------------------------- the harness
# tools/vcan-vm itself in a booted VM: argv, environment and cwd reach the job verbatim, its
# stdout, stderr and exit code come back apart, the host's /tmp stays out, and two processes
# exchange frames on the guest's vcan0. Here, after the job (same file, so the same pytest
# process), so that the two boots never overlap: two guests of 2 vCPUs on 2 cores slowed the
# job's real-time drive. The harness's tests that need no VM are in tests/test_vcan_vm.py.
FRAMES = 1000

HARNESS_JOB = """#!/bin/sh
# Runs inside the VM with the test's cwd (the project root) and environment.
if [ -e "$STALE" ]; then echo "the host's /tmp is visible in the guest" >&2; exit 90; fi
"$PY" -c 'import json, os, sys; print(json.dumps([sys.argv[1:], os.getcwd()]))' "$@" > "$OUT/args.json"
echo to-stderr >&2
"$PY" tools/vcan_probe.py pair --count "$FRAMES" > "$OUT/probe.json" || exit 91
if [ -e /tmp/pwned ]; then exit 92; fi
echo probe-done
exit 7
"""


def test_two_processes_exchange_frames_over_socketcan_in_the_vm(tmp_path: Path) -> None:
    check = subprocess.run(
        [sys.executable, str(VM), "--check"], capture_output=True, text=True, timeout=60
    )
    if check.returncode != 0:
        pytest.skip((check.stdout + check.stderr).strip() or "vcan-vm --check failed silently")
    out = tmp_path / "out"
    out.mkdir()
    stale = Path("/tmp", f"vcan-vm-stale-{uuid.uuid4().hex}")
    stale.write_text("host only\n")
    script = tmp_path / "job.sh"
    script.write_text(HARNESS_JOB)
    argv = ["a b", "$(touch /tmp/pwned)", "it's", "*", ""]
    env = dict(os.environ, STALE=str(stale), OUT=str(out), PY=sys.executable, FRAMES=str(FRAMES))
    try:
        r = subprocess.run(
            [sys.executable, str(VM), "--timeout", "200", "--rw", str(out), "--script", str(script)]
            + ["--", *argv],
            capture_output=True,
            text=True,
            env=env,
            cwd=ROOT,
            timeout=VM_LOCK_WAIT_S + 260,  # a suite beside this one may hold the VM lock
        )
    finally:
        stale.unlink()
    assert r.returncode == 7, f"exit {r.returncode}\nstdout: {r.stdout}\nstderr: {r.stderr}"
    assert "probe-done" in r.stdout and "to-stderr" not in r.stdout
    assert "to-stderr" in r.stderr
    assert json.loads((out / "args.json").read_text()) == [argv, str(ROOT)]
    probe = json.loads((out / "probe.json").read_text().strip().splitlines()[-1])
    assert probe["interface"] == "socketcan" and probe["channel"] == "vcan0"
    assert probe["kernel"] != os.uname().release  # it ran on the VM's kernel, not ours
    assert probe["sender_pid"] != probe["pid"]  # sender and receiver were two processes
    assert probe["sender"]["sent"] == FRAMES and probe["sender"]["acked"] == FRAMES
    assert probe["received"] == FRAMES
    assert probe["duplicates"] == 0
    assert probe["in_order"] is True
    assert probe["frames_per_s"] > 0
