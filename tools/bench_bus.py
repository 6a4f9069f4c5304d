"""CAN bus: frames per SYNC cycle and bus load at the configured bit rate (1 Mbit/s),
computed from the frames a run logged (its can.log, candump format), each frame counted at
its worst-case length with bit stuffing.

Worst-case length of a classical CAN frame with an 11-bit identifier and n data bytes
(Davis, Burns, Bril, Lukkien 2007, eq. 15, including the 3-bit interframe space):
    bits(n) = 8 n + 47 + floor((34 + 8 n - 1) / 4)
Baseline, in the same invocation: the same frames without stuffing (8 n + 47 bits), the
load no encoding can go below; the goal is a worst-case load <= 25 %.

The load is taken over wall time of a real-time run (wall time = rover time there); per
SYNC cycle it is the frames between two SYNCs. Without --can-log a 10 s real-time drive
is run first.

Usage: .venv/bin/python tools/bench_bus.py [--can-log PATH] [--bitrate BPS]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SYNC_ID = 0x080
GOAL_LOAD = 0.25


def worst_bits(n: int) -> int:
    return 8 * n + 47 + (34 + 8 * n - 1) // 4


def plain_bits(n: int) -> int:
    return 8 * n + 47


def parse(path: Path) -> list[tuple[float, int, int]]:
    """(timestamp s, can id, data length) of every frame of a candump log."""
    out = []
    for line in path.read_text().splitlines():
        parts = line.split()
        if len(parts) < 3 or "#" not in parts[2]:
            continue
        cid, data = parts[2].split("#", 1)
        if data.startswith("R"):  # remote frame: no data field
            n = 0
        else:
            n = len(data) // 2
        out.append((float(parts[0].strip("()")), int(cid, 16), n))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--can-log", type=Path, default=None)
    ap.add_argument("--bitrate", type=float, default=1e6, help="bit/s")
    ap.add_argument("--duration", type=float, default=10.0, help="s of the run without --can-log")
    args = ap.parse_args()
    log = args.can_log
    if log is None:
        out = Path(tempfile.mkdtemp(prefix="bench_bus-"))
        cmd = [str(Path(sys.executable).parent / "rover-hil"), "drive", "--realtime"]
        cmd += ["--duration", f"{args.duration:g}", "--out", str(out)]
        subprocess.run(cmd, cwd=ROOT, capture_output=True, check=False)
        log = out / "can.log"
    frames = parse(log)
    syncs = [i for i, (_, cid, _) in enumerate(frames) if cid == SYNC_ID]
    if len(syncs) < 3:
        raise SystemExit(f"{log}: fewer than 3 SYNC frames, nothing to measure")
    # Steady state: from the first SYNC to the last (bring-up SDO traffic excluded).
    body = frames[syncs[0] : syncs[-1]]
    per_cycle = np.diff(syncs)
    t = np.array([f[0] for f in body])
    span = t[-1] - t[0]
    worst = sum(worst_bits(n) for _, _, n in body)
    plain = sum(plain_bits(n) for _, _, n in body)
    load_w = worst / span / args.bitrate
    load_p = plain / span / args.bitrate
    # Worst 1 s window of the run.
    wbits = np.array([worst_bits(n) for _, _, n in body], dtype=float)
    csum = np.concatenate([[0.0], np.cumsum(wbits)])
    j = np.searchsorted(t, t + 1.0)
    peak = float(np.max(csum[j] - csum[: len(t)])) / args.bitrate if span > 1.0 else load_w
    print(f"CAN from {log}: {len(syncs) - 1} SYNC cycles, {span:.1f} s, {args.bitrate:g} bit/s")
    print(
        f"CAN frames per SYNC cycle : p50 {np.median(per_cycle):.0f}, p99 "
        f"{np.percentile(per_cycle, 99):.0f}, mean {per_cycle.mean():.2f} (a cycle after a "
        "skipped SYNC holds two cycles' frames)"
    )
    print(
        f"CAN bus load, mean        : baseline unstuffed {100 * load_p:5.2f} %, ours worst-case "
        f"stuffed {100 * load_w:5.2f} %, ratio {load_w / load_p:4.2f}; goal <= "
        f"{100 * GOAL_LOAD:.0f} % [{'ok' if load_w <= GOAL_LOAD else 'MISSED'}]"
    )
    print(
        f"CAN bus load, worst 1 s   : ours {100 * peak:5.2f} %, ratio to goal "
        f"{peak / GOAL_LOAD:4.2f} [{'ok' if peak <= GOAL_LOAD else 'MISSED'}]"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
