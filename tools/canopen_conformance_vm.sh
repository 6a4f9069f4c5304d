#!/bin/sh
# CiA 301/402 conformance on SocketCAN vcan0, inside tools/vcan-vm (tests/test_canopen_conformance.py,
# `make test-vcan`):
#     tools/vcan-vm --rw OUT --script tools/canopen_conformance_vm.sh -- OUT [SCALE]
# firmware-sim runs as its own process; tools/canopen_conformance.py checks it over a raw AF_CAN
# socket (no python-can in the checker: its import costs seconds here); then a short real-time
# drive against it leaves OUT/run/can.log for the master-side checks (made on the host).
# Writes into OUT: sim.out/.err/.rc, conformance.json/.out/.err/.rc, drive.json/.err/.rc,
# run/ and times.txt (guest uptime at each phase). Exit 0 only if every step exited 0.
#
# Environment: BIN (default .venv/bin), READY_S (default 300), HOST_S (optional: scale the
# drive's wall-clock limits by the guest's speed factor, tools/guest_speed.py).
set -u
OUT=${1:?usage: canopen_conformance_vm.sh OUT_DIR [SCALE]}
SCALE=${2:-10}
BIN=${BIN:-.venv/bin}
READY_S=${READY_S:-300}

stamp() { echo "$1 $(cut -d' ' -f1 /proc/uptime)" >> "$OUT/times.txt"; }

# vcan0 able to carry FD frames (MTU 72), so that the FD check puts them on the bus at all;
# the drives' classic sockets must still never see them.
ip link set vcan0 down && ip link set vcan0 mtu 72 && ip link set vcan0 up || exit 4

stamp start
"$BIN/firmware-sim" --bus vcan --no-camera > "$OUT/sim.out" 2> "$OUT/sim.err" &
SIM=$!
stamp sim_started

# The checker waits for the simulator itself: it resets the nodes until all eight boot.
"$BIN/python" tools/canopen_conformance.py --channel vcan0 --scale "$SCALE" \
    --ready-timeout "$READY_S" --json "$OUT/conformance.json" \
    > "$OUT/conformance.out" 2> "$OUT/conformance.err"
echo $? > "$OUT/conformance.rc"
stamp conformance_done

# The guest runs Python 30-50x slower than the host (docs/vcan.md): only wall-clock limits are
# widened, as in tools/vcan_session.sh (and the heartbeat consumer time, as the sim profile
# does: a starved receive thread sees beats late); the SYNC period is not judged here.
# 3 s of rover time per SCALE: in the TCG guest a sensor step takes a few hundred ms, and a
# 3 s drive gave 9-12 SYNCs, at the conformance report's floor of 10 intervals.
# With HOST_S (the host's workload time, tools/guest_speed.py measure-host; the test passes
# it), every wall-clock limit is also scaled by F measured right here, before the drive, as in
# tools/vcan_session.sh: at load 10-11 the fixed allowances alone ended the drive with a stall
# (its 2 s) while the guest missed 98.6 % of its deadlines.
# The fixed allowances stay floors of the scaled ones (guest_speed.py job --floor).
FLOORS="drives.sdo_timeout_s=5 drives.state_timeout_s=5 drives.boot_timeout_s=60 drives.heartbeat_timeout_ms=1000"
LIMITS=""
for kv in $FLOORS; do LIMITS="$LIMITS --set $kv"; done
FLOOR_ARGS=""
for kv in $FLOORS; do FLOOR_ARGS="$FLOOR_ARGS --floor $kv"; done
# shellcheck disable=SC2086  # FLOOR_ARGS: --floor pairs, split on purpose
if [ -n "${HOST_S:-}" ] && "$BIN/python" tools/guest_speed.py job "$HOST_S" "$OUT" $FLOOR_ARGS > /dev/null; then
    LIMITS=""
    while read -r kv; do LIMITS="$LIMITS --set $kv"; done < "$OUT/limits.txt"
fi
stamp speed
# shellcheck disable=SC2086  # LIMITS: --set pairs, split on purpose
"$BIN/rover-hil" $LIMITS --set control.safety.max_consecutive_overruns=100000 \
    drive --bus vcan --realtime --duration "$((3 * SCALE))" --no-camera --json --out "$OUT/run" \
    > "$OUT/drive.json" 2> "$OUT/drive.err"
echo $? > "$OUT/drive.rc"
stamp drive_done

kill -TERM "$SIM"
wait "$SIM"
echo $? > "$OUT/sim.rc"
stamp end
[ "$(cat "$OUT/conformance.rc")" = 0 ] && [ "$(cat "$OUT/drive.rc")" = 0 ]
