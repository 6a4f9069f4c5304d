"""python-can SocketCAN check for vcan0 (run inside tools/vcan-vm): frames/s, latency, order.

    python tools/vcan_probe.py pair [--count N]   # receives here, a second process sends
    python tools/vcan_probe.py loop [--count N]   # one process opens vcan0 twice
    python tools/vcan_probe.py recv|send ...      # the two halves `pair` starts

`pair` is what users do (bridge and simulator as two processes on one bus). vcan drops frames
when a receiving socket's buffer is full instead of blocking the sender, so the sender keeps
at most --window frames unacknowledged; the receiver acknowledges on a second CAN ID. Each
data frame carries its sequence number and the sender's CLOCK_MONOTONIC time in microseconds
(shared by all processes of one machine), so the receiver measures one-way latency.

Prints one JSON object on stdout (last line) and a one-line summary on stderr; exits 0 only
if every frame arrived exactly once and in order.
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

DATA_ID = 0x123
ACK_ID = 0x124
FRAME = struct.Struct("<II")  # sequence number, sender monotonic time in us (mod 2**32)
ACK = struct.Struct("<I")  # number of frames received so far
WRAP = 1 << 32


def _now_us() -> int:
    return (time.monotonic_ns() // 1000) % WRAP


def _can() -> Any:
    # Imported lazily: `import can` takes ~3 s under qemu's software emulation, and the `pair`
    # parent process, which only starts the two halves, does not need it.
    import can

    return can


def _bus(channel: str, can_id: int) -> Any:
    can = _can()
    filters = [{"can_id": can_id, "can_mask": 0x7FF, "extended": False}]
    return can.Bus(interface="socketcan", channel=channel, can_filters=filters)


def _percentile(sorted_values: list[float], q: float) -> float:
    if not sorted_values:
        return float("nan")
    i = min(len(sorted_values) - 1, max(0, round(q * (len(sorted_values) - 1))))
    return sorted_values[i]


def _latency_stats(lat_us: list[float]) -> dict[str, float]:
    s = sorted(lat_us)
    return {
        "p50": _percentile(s, 0.5),
        "p99": _percentile(s, 0.99),
        "max": s[-1] if s else float("nan"),
    }


def _say_ready() -> None:
    print("ready", flush=True)


def receive(
    channel: str,
    count: int,
    ack_every: int,
    idle_timeout: float,
    on_ready: Callable[[], None] = _say_ready,
) -> dict:
    """Receive `count` data frames, acknowledging every `ack_every`; report order and timing.
    `on_ready` runs once the receiving socket exists: the sender must not start before."""
    can = _can()
    data_bus = _bus(channel, DATA_ID)
    ack_bus = can.Bus(interface="socketcan", channel=channel, can_filters=[])
    try:
        on_ready()
        seqs: list[int] = []
        lat: list[float] = []
        t_first = t_last = 0.0
        while len(seqs) < count:
            msg = data_bus.recv(timeout=idle_timeout)
            if msg is None:
                break  # the sender stalled or frames were lost: reported below
            now = _now_us()
            t_last = time.monotonic()
            if not seqs:
                t_first = t_last
            seq, sent_us = FRAME.unpack(msg.data)
            seqs.append(seq)
            lat.append((now - sent_us) % WRAP)
            if len(seqs) % ack_every == 0 or len(seqs) == count:
                ack_bus.send(
                    can.Message(
                        arbitration_id=ACK_ID, data=ACK.pack(len(seqs)), is_extended_id=False
                    )
                )
    finally:
        data_bus.shutdown()
        ack_bus.shutdown()
    span = t_last - t_first
    return {
        "received": len(seqs),
        "in_order": seqs == list(range(len(seqs))),
        "duplicates": len(seqs) - len(set(seqs)),
        "frames_per_s": (len(seqs) - 1) / span if span > 0 else float("nan"),
        "latency_us": _latency_stats(lat),
    }


def send(channel: str, count: int, window: int, idle_timeout: float) -> dict:
    """Send `count` data frames with at most `window` of them unacknowledged."""
    can = _can()
    data_bus = can.Bus(interface="socketcan", channel=channel, can_filters=[])
    ack_bus = _bus(channel, ACK_ID)
    acked = 0
    try:
        # Started together with the receiver (both pay the import time at once); the first
        # frame goes out only when the receiver's socket exists.
        if sys.stdin.readline().strip() != "go":
            return {"sent": 0, "acked": 0, "error": "no go from the pair process"}
        t0 = time.monotonic()
        for seq in range(count):
            while seq - acked >= window:
                msg = ack_bus.recv(timeout=idle_timeout)
                if msg is None:
                    return {"sent": seq, "acked": acked, "error": "no acknowledgement"}
                acked = max(acked, ACK.unpack(msg.data)[0])
            data = FRAME.pack(seq, _now_us())
            data_bus.send(can.Message(arbitration_id=DATA_ID, data=data, is_extended_id=False))
        while acked < count:
            msg = ack_bus.recv(timeout=idle_timeout)
            if msg is None:
                return {"sent": count, "acked": acked, "error": "no final acknowledgement"}
            acked = max(acked, ACK.unpack(msg.data)[0])
        return {"sent": count, "acked": acked, "seconds": time.monotonic() - t0}
    finally:
        data_bus.shutdown()
        ack_bus.shutdown()


def pair(channel: str, count: int, window: int, idle_timeout: float) -> dict:
    """This process receives; a second process (`send`) sends. Returns the merged reports."""
    me = [sys.executable, os.path.abspath(__file__)]
    common = ["--channel", channel, "--count", str(count), "--timeout", str(idle_timeout)]
    t0 = time.monotonic()
    # Started first so that both processes pay python-can's import time at once.
    tx = subprocess.Popen(
        [*me, "send", *common, "--window", str(window)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:

        def go() -> None:
            tx.stdin.write("go\n")
            tx.stdin.flush()

        result = receive(channel, count, max(1, window // 2), idle_timeout, on_ready=go)
        tx_out, _ = tx.communicate(timeout=idle_timeout + 60)
    finally:
        if tx.poll() is None:
            tx.kill()
            tx.wait()
    if tx.returncode != 0:
        raise SystemExit(f"vcan_probe: sender exit {tx.returncode}: {tx_out.strip()}")
    result["sender"] = json.loads(tx_out.strip().splitlines()[-1])
    result["sender_pid"], result["window"] = tx.pid, window
    result["wall_s"] = time.monotonic() - t0
    return result


def loop(channel: str, count: int, idle_timeout: float) -> dict:
    """One process, vcan0 opened twice: ping-style latency, then a burst for frames/s."""
    can = _can()
    a = can.Bus(interface="socketcan", channel=channel)
    b = _bus(channel, DATA_ID)
    try:
        lat, seqs = [], []
        for seq in range(count):  # one frame in flight: the unloaded send -> recv latency
            t = time.perf_counter()
            a.send(
                can.Message(
                    arbitration_id=DATA_ID, data=FRAME.pack(seq, _now_us()), is_extended_id=False
                )
            )
            msg = b.recv(timeout=idle_timeout)
            if msg is None:
                break
            lat.append((time.perf_counter() - t) * 1e6)
            seqs.append(FRAME.unpack(msg.data)[0])
        burst = 64  # well below a socket buffer's capacity, so vcan drops nothing
        t0 = time.perf_counter()
        done = 0
        while done < count:
            n = min(burst, count - done)
            for i in range(n):
                a.send(
                    can.Message(
                        arbitration_id=DATA_ID, data=FRAME.pack(done + i, 0), is_extended_id=False
                    )
                )
            for _ in range(n):
                msg = b.recv(timeout=idle_timeout)
                if msg is None:
                    break
                seqs.append(count + FRAME.unpack(msg.data)[0])
            done += n
        rate = count / (time.perf_counter() - t0)
    finally:
        a.shutdown()
        b.shutdown()
    return {
        "received": len(seqs),
        "in_order": seqs == list(range(2 * count)),
        "duplicates": len(seqs) - len(set(seqs)),
        "frames_per_s": rate,
        "latency_us": _latency_stats(lat),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("mode", choices=("pair", "loop", "recv", "send"))
    ap.add_argument("--channel", default="vcan0")
    ap.add_argument("--count", type=int, default=2000, help="frames to send")
    ap.add_argument(
        "--window", type=int, default=32, help="unacknowledged frames allowed (pair/send)"
    )
    ap.add_argument("--ack-every", type=int, default=16, help="(recv)")
    ap.add_argument(
        "--timeout", type=float, default=10.0, help="seconds without a frame before giving up"
    )
    args = ap.parse_args(argv)
    if args.count < 1 or args.window < 1 or args.ack_every < 1 or args.timeout <= 0:
        ap.error("--count, --window, --ack-every must be >= 1 and --timeout > 0")
    if args.mode == "recv":
        result = receive(args.channel, args.count, args.ack_every, args.timeout)
    elif args.mode == "send":
        result = send(args.channel, args.count, args.window, args.timeout)
    elif args.mode == "pair":
        result = pair(args.channel, args.count, args.window, args.timeout)
    else:
        result = loop(args.channel, args.count, args.timeout)
    result.update(mode=args.mode, interface="socketcan", channel=args.channel, count=args.count)
    result.update(kernel=os.uname().release, pid=os.getpid())
    print(json.dumps(result), flush=True)
    if args.mode in ("recv", "send"):
        return 0 if "error" not in result else 1
    ok = result["received"] == (2 if args.mode == "loop" else 1) * args.count and result["in_order"]
    lat = result["latency_us"]
    print(
        f"vcan_probe {args.mode}: {result['received']} frames {'in order' if result['in_order'] else 'OUT OF ORDER'}, "
        f"{result['frames_per_s']:.0f} frames/s, latency p50 {lat['p50']:.0f} us p99 {lat['p99']:.0f} us "
        f"(kernel {result['kernel']})",
        file=sys.stderr,
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
