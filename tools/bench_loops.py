"""Loop timing of the running bridge in real time: lateness (wake - absolute deadline) p50,
p99 and max of the 50 Hz sensor loop and the 5 Hz control loop of
`rover-hil drive --realtime` against the built-in simulator, idle and with one busy process
beside it, beside two baselines of the same periods measured in the same invocation under
the same load:
- a bare thread per loop doing time.sleep to absolute deadlines (t0 + k T),
- stdlib asyncio, one task per loop doing asyncio.sleep to absolute deadlines.
All three skip a deadline missed by a whole period and count it as an overrun (the
RealtimeScheduler's policy), so their lateness figures mean the same. The baselines do no
work; the bridge does its whole cycle (CAN, serial, VO, estimator,
controller, telemetry) and shares its process with the simulator. Goal: the bridge's p99
no worse than the bare thread's.

Two phases (each `--duration` s): idle, then with a busy process (a pure-Python spin loop)
beside them. In each phase the baselines run in their own process AT THE SAME TIME as the
bridge's loops (started once the bridge has printed its first progress line, i.e. after its
bring-up), so the host's stalls (a shared VM: even a bare thread misses several % of its
20 ms deadlines by a whole period) hit all three alike; run one after the other, the load of
the other jobs on the machine drifted between the phases and the ratios swung 0.2x-3x. The
baselines only sleep, so they take no CPU the bridge would need. A second bare-thread
process runs beside them: the factor by which the two identical bare threads' p99 differ
is printed as the run's noise floor, against which the bridge's ratio is read (p99 of 300
control wake-ups is the third-worst one).

Usage: .venv/bin/python tools/bench_loops.py [--duration S] [--quick] [--keep DIR]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
PERIODS = {"sensor": 1.0 / 50.0, "control": 1.0 / 5.0}  # s: config/control.yaml loops


def _pct(lat_ms: list[float]) -> dict:
    """Same figures as rover_hil.runtime.loops.LoopStats; the last entry is the overruns."""
    lat, overruns = lat_ms[:-1], int(lat_ms[-1])
    a = np.asarray(lat) if lat else np.zeros(1)
    return {
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
        "cycles": len(lat),
        "overruns": overruns,
    }


def _late(period: float, deadline: float, k: int, out: list[float], skip: list[int]) -> int:
    """Record one wake-up the way RealtimeScheduler does: a wake a whole period late skips
    the missed deadlines (counted as overruns, not as lateness); returns the next k."""
    lateness = time.monotonic() - deadline
    if lateness >= period:
        missed = int(lateness // period) + 1
        skip[0] += missed
        return k + missed
    out.append(lateness * 1e3)
    return k + 1


def _delays(period: float, t0: float, until: float, out: list[float]) -> Iterator[float]:
    """The deadline schedule both baselines share: yields how long to sleep until the next
    deadline, records the wake-up when resumed, and appends the overrun count at the end."""
    k, skip = 0, [0]
    while True:
        deadline = t0 + k * period
        if deadline > until:
            out.append(skip[0])
            return
        yield deadline - time.monotonic()
        k = _late(period, deadline, k, out, skip)


def _thread_loop(period: float, t0: float, until: float, out: list[float]) -> None:
    for delay in _delays(period, t0, until, out):
        if delay > 0:
            time.sleep(delay)


async def _async_loop(period: float, t0: float, until: float, out: list[float]) -> None:
    for delay in _delays(period, t0, until, out):
        if delay > 0:
            await asyncio.sleep(delay)


def baselines(duration_s: float) -> dict:
    """Both baselines at once: thread loops in their own threads, asyncio loops in the main
    thread's event loop (they only sleep, so they barely disturb each other)."""
    res: dict = {"thread": {}, "asyncio": {}}
    t0 = time.monotonic() + 0.2
    until = t0 + duration_s
    threads = []
    for name, period in PERIODS.items():
        lst: list[float] = []
        res["thread"][name] = lst
        th = threading.Thread(target=_thread_loop, args=(period, t0, until, lst), daemon=True)
        th.start()
        threads.append(th)

    async def run_async() -> None:
        tasks = []
        for name, period in PERIODS.items():
            lst: list[float] = []
            res["asyncio"][name] = lst
            tasks.append(asyncio.create_task(_async_loop(period, t0, until, lst)))
        await asyncio.gather(*tasks)

    asyncio.run(run_async())
    for th in threads:
        th.join()
    return {kind: {n: _pct(v) for n, v in loops.items()} for kind, loops in res.items()}


BRIDGE_MARGIN_S = 2.0  # the bridge runs this much longer than the baselines beside it
BRING_UP_TIMEOUT_S = 120.0


def bridge_with_baselines(duration_s: float, out: Path) -> tuple[dict, dict]:
    """(bridge figures, baseline figures), the baselines measured while the bridge runs."""
    cmd = [str(BIN / "rover-hil"), "drive", "--realtime"]
    cmd += ["--duration", f"{duration_s + BRIDGE_MARGIN_S:g}", "--path", "straight"]
    cmd += ["--out", str(out)]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    started = threading.Event()
    err: list[str] = []

    def drain() -> None:  # keeps the pipe from filling; the first progress line = loops run
        assert proc.stderr is not None
        for line in proc.stderr:
            err.append(line)
            if line.startswith("t "):
                started.set()
        started.set()

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    if not started.wait(BRING_UP_TIMEOUT_S):
        proc.kill()
        raise SystemExit(f"{' '.join(cmd)}: no progress within {BRING_UP_TIMEOUT_S:g} s")
    base = run_baselines_children(duration_s) if proc.poll() is None else None
    rc = proc.wait()
    reader.join(5.0)
    if rc not in (0, 1) or base is None:
        raise SystemExit(f"{' '.join(cmd)} failed ({rc}): {''.join(err).strip()[-400:]}")
    return _bridge_figures(out), base


def _bridge_figures(out: Path) -> dict:
    s = json.loads((out / "summary.json").read_text())
    res = {}
    for name in PERIODS:
        lp = s["loops"][name]
        res[name] = {**lp["lateness_ms"], "cycles": lp["cycles"], "overruns": lp["overruns"]}
    res["exit"] = s["exit_reason"]
    return res


def run_baselines_children(duration_s: float) -> dict:
    """The baselines in their own process, like the bridge (a fresh interpreter), and a
    second bare-thread process at the same time: how far two identical bare threads differ
    in one run is the noise floor the bridge's ratio is read against."""
    cmd = [sys.executable, __file__, "--baselines-only", f"{duration_s:g}"]
    procs = [subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True) for _ in "ab"]
    outs = [p.communicate()[0] for p in procs]
    for p in procs:
        if p.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)} failed ({p.returncode})")
    a, b = (json.loads(o) for o in outs)
    return {"thread": a["thread"], "asyncio": a["asyncio"], "thread_b": b["thread"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="seconds per phase")
    ap.add_argument("--quick", action="store_true", help="10 s phases")
    ap.add_argument("--keep", type=Path, default=None, help="keep the bridge runs here")
    ap.add_argument("--baselines-only", type=float, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.baselines_only is not None:
        print(json.dumps(baselines(args.baselines_only)))
        return 0
    dur = 10.0 if args.quick else args.duration
    keep = args.keep or Path(tempfile.mkdtemp(prefix="bench_loops-"))
    results = {}
    for load in ("idle", "busy"):
        busy = None
        if load == "busy":
            busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
            time.sleep(0.5)
        try:
            br, base = bridge_with_baselines(dur, keep / f"realtime-{load}")
        finally:
            if busy is not None:
                busy.kill()
                busy.wait()
        results[load] = {**base, "bridge": br}
    print(
        f"loop lateness [ms], real time, {dur:g} s per phase, baselines measured while the "
        f"bridge runs; bridge runs in {keep}"
    )
    ok = True
    for load, r in results.items():
        for name in PERIODS:
            th, aio, br = r["thread"][name], r["asyncio"][name], r["bridge"][name]
            for q in ("p50", "p99", "max"):
                ratio = br[q] / th[q] if th[q] > 0 else float("inf")
                print(
                    f"lateness {load:4s} {name:7s} {q:3s}: baseline thread {th[q]:8.3f}, "
                    f"asyncio {aio[q]:8.3f}, ours bridge {br[q]:8.3f}, "
                    f"ratio ours/thread {ratio:6.2f}"
                )
            if br["p99"] > th["p99"]:
                ok = False
            tb = r["thread_b"][name]["p99"]
            spread = max(tb / th["p99"], th["p99"] / tb) if min(tb, th["p99"]) > 0 else math.inf
            verdict = "within" if br["p99"] <= th["p99"] * spread else "beyond"
            print(
                f"noise    {load:4s} {name:7s} p99: a second bare thread {tb:8.3f}, two bare "
                f"threads differ {spread:5.2f}x: ours/thread {verdict} that spread"
            )
            print(
                f"overruns {load:4s} {name:7s}    : baseline thread {th['overruns']} of "
                f"{th['cycles'] + th['overruns']}, asyncio {aio['overruns']} of "
                f"{aio['cycles'] + aio['overruns']}, ours bridge {br['overruns']} of "
                f"{br['cycles'] + br['overruns']} deadlines (exit {r['bridge']['exit']})"
            )
    print(f"goal bridge p99 <= bare thread p99: {'met' if ok else 'MISSED'}")
    print(f"can.log for tools/bench_bus.py: {keep / 'realtime-idle' / 'can.log'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
