"""Real SocketCAN, two processes: `firmware-sim --bus vcan` in the background, then
`rover-hil bench --bus vcan` and a short `rover-hil drive --bus vcan --realtime`, on vcan0
through python-can's socketcan interface, inside the VM of tools/vcan-vm (job script:
tools/vcan_session.sh). SKIPPED with the one-line reason of `tools/vcan-vm --check` when the
VM cannot boot here (pytest -ra lists it). Prints the VM timings, the bench figures and the
SYNC jitter measured on vcan0 (from the drive's can.log and the bench's own SYNC record).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
VM = ROOT / "tools" / "vcan-vm"
SESSION = ROOT / "tools" / "vcan_session.sh"
DRIVE_S = 5
VM_TIMEOUT_S = 840  # measured 170-220 s for the whole job; TCG follows the host's load
SYNC_ID = 0x080

pytestmark = [pytest.mark.vcan, pytest.mark.timeout(VM_TIMEOUT_S + 120)]


def _tail(path: Path, n: int = 15) -> str:
    if not path.exists():
        return f"--- {path.name}: (missing)"
    lines = path.read_text(errors="replace").splitlines()[-n:]
    return f"--- {path.name} (last {len(lines)} lines)\n" + "\n".join(lines)


def _diagnostics(out: Path) -> str:
    names = ["sim.out", "sim.err", "bench.err", "drive.err", "times.txt"]
    parts = [_tail(out / n) for n in names]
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


def test_firmware_sim_bench_and_drive_as_two_processes_on_vcan0(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    check = subprocess.run(
        [sys.executable, str(VM), "--check"], capture_output=True, text=True, timeout=60
    )
    if check.returncode != 0:
        pytest.skip((check.stdout + check.stderr).strip() or "vcan-vm --check failed silently")
    out = tmp_path / "out"
    out.mkdir()
    t0 = time.monotonic()
    r = subprocess.run(
        [sys.executable, str(VM), "--timeout", str(VM_TIMEOUT_S), "--rw", str(out)]
        + ["--script", str(SESSION), "--", str(out), str(DRIVE_S)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=VM_TIMEOUT_S + 60,
    )
    wall = time.monotonic() - t0
    assert r.returncode == 0, (
        f"VM job exit {r.returncode}\nstdout: {r.stdout[-2000:]}\nstderr: {r.stderr[-2000:]}\n"
        + _diagnostics(out)
    )
    assert (out / "bench.rc").read_text().strip() == "0", _diagnostics(out)
    assert (out / "drive.rc").read_text().strip() == "0", _diagnostics(out)
    assert (out / "sim.rc").read_text().strip() == "0", _diagnostics(out)

    # The bench ran against the other process over socketcan, and every test passed.
    rep = json.loads((out / "bench.json").read_text())
    assert rep["bus"]["interface"] == "socketcan" and rep["bus"]["channel"] == "vcan0"
    assert rep["simulator"] is None  # the far end was firmware-sim, not in-process
    assert rep["passed"] is True and rep["failed"] == [] and rep["skipped"] == []
    assert [n["identity"]["serial"] for n in rep["nodes"]] == list(range(1, 9))
    # The drive: to its duration, with the serial ptys and camera socket of firmware-sim.
    summary = json.loads((out / "run" / "summary.json").read_text())
    assert summary["exit_reason"] == "duration", summary.get("exit_detail")
    assert summary["clock"] == "wall" and summary["ground_truth"] is False
    assert summary["serial"]["gyro"]["frames"] > 0
    assert summary["serial"]["inclinometer"]["frames"] > 0
    assert summary["vo"]["frames"] > 0
    # SYNC on vcan0, as the drive's can.log recorded it (kernel receive timestamps).
    iv = sync_intervals(out / "run" / "can.log")
    assert iv.size >= 5 and np.all(iv > 0)
    period = 1.0 / 50.0
    jitter = np.abs(iv - period)

    times = _times(out)
    by = {t["name"]: t for t in rep["tests"]}
    lines = [
        "",
        "vcan two-process session (tools/vcan-vm, qemu TCG):",
        f"  VM wall {wall:.1f} s; guest uptime at job start {times['start']:.1f} s, "
        f"firmware-sim ready after {times['sim_ready'] - times['start']:.1f} s, "
        f"bench {times['bench_done'] - times['sim_ready']:.1f} s, "
        f"drive ({DRIVE_S} s) {times['drive_done'] - times['bench_done']:.1f} s",
        f"  bench ({rep['duration_s']:.1f} s, motors {rep['motors']}):",
    ]
    for t in rep["tests"]:
        figs = ", ".join(
            f"{c['name']} {c['value']:.4g}"
            if isinstance(c["value"], float)
            else f"{c['name']} {c['value']}"
            for c in t["checks"]
        )
        lines.append(f"    {t['name']:<26} {t['status']:<5} {figs}")
    s = rep["sync"]
    lines += [
        f"  bench SYNC (own record): {s['syncs']} SYNCs, interval p50 {s['interval_ms']['p50']} ms "
        f"p99 {s['interval_ms']['p99']} ms max {s['interval_ms']['max']} ms, "
        f"{s['overruns']} deadlines skipped",
        f"  drive SYNC on vcan0 (can.log), interval: {_stats_ms(iv)}",
        f"  drive SYNC jitter |interval - 20 ms|: {_stats_ms(jitter)}",
        f"  drive loops: {json.dumps(summary['loops'].get('sensor', {}))}",
    ]
    assert by["node 1 velocity step"]["status"] == "pass"
    with capsys.disabled():
        print("\n".join(lines))
