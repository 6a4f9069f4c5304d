#!/bin/sh
# The VM job: the rover's hardware path, with every part real that the guest kernel gives.
# firmware-sim runs as a separate process on SocketCAN vcan0 (python-can's socketcan
# interface) with its serial lines on ptys; `rover-hil bench` and `rover-hil drive --realtime`
# talk to it exactly as to the rover: the drive's bus profile is a plain socketcan one, its
# serial ports are the ptys and its camera is a real V4L2 device of the guest kernel's vivid
# driver, opened by V4L2Camera through OpenCV's V4L2 backend. The drive prints its table
# (no --json).
# Runs inside tools/vcan-vm (tests/test_vcan_two_process.py, `make test-vcan`):
#     HOST_S=$(tools/guest_speed.py measure-host) \
#     tools/vcan-vm --module "vivid ..." --rw OUT --script tools/vcan_session.sh -- OUT [DRIVE_S]
# Writes into OUT: factor.txt, limits.txt and job-limits.txt (the guest speed factor and the
# limits derived from it), sim.out/.err/.rc, bench.json/.err/.rc, camera.json or camera.skip,
# drive_s.txt, drive.out (the table)/.err/.rc, run/ (the drive's run directory) and times.txt
# (guest uptime per phase).
# Exit 0 only if the simulator came up and the bench and the drive exited 0.
#
# Every wall-clock limit here is derived from one measured guest speed factor F (guest time
# / host time of tools/guest_speed.py's workload; HOST_S is the host's, measured just before
# the VM): Python under qemu's software emulation runs tens of times slower, and with the
# host's load. This job checks function and protocol, not timing (docs/vcan.md).
#
# Environment: BIN (default .venv/bin), MOTORS (node IDs for the bench, default "1 5": one
# drive and one steering motor keep the job short), HOST_S (required), VIDEO_WIDTH,
# VIDEO_HEIGHT, VIDEO_FPS (what to ask of the vivid camera; default 320x180 at 30).
# Each phase is one function; phases added later go beside them.
set -u
OUT=${1:?usage: vcan_session.sh OUT_DIR [DRIVE_S]}
DRIVE_S=${2:-5}
BIN=${BIN:-.venv/bin}
MOTORS=${MOTORS:-1 5}
VIDEO_WIDTH=${VIDEO_WIDTH:-320}
VIDEO_HEIGHT=${VIDEO_HEIGHT:-180}
VIDEO_FPS=${VIDEO_FPS:-30}
LINK=/tmp/rover-hil-sim  # config/bus/vcan.yaml sim_link_dir

stamp() { echo "$1 $(cut -d' ' -f1 /proc/uptime)" >> "$OUT/times.txt"; }
sets_of() { s=""; while read -r kv; do s="$s --set $kv"; done < "$1"; echo "$s"; }  # KEY=VALUE lines

phase_speed() {  # F and the limits derived from it: LIMITS holds "--set K=V ..." for both sides
    # One Python start (about a second each at F 20): factor.txt, limits.txt, job-limits.txt.
    "$BIN/python" tools/guest_speed.py job "${HOST_S:?HOST_S: the host's workload time}" "$OUT" \
        > /dev/null || return 1
    LIMITS=$(sets_of "$OUT/limits.txt")
    READY_S=$(sed -n 's/^ready_s=//p' "$OUT/job-limits.txt")
    CAMERA_S=$(sed -n 's/^camera_s=//p' "$OUT/job-limits.txt")
    [ -n "$READY_S" ] && [ -n "$CAMERA_S" ] || return 1
    stamp speed
}

phase_sim() {  # firmware-sim in the background; its camera is not needed (vivid is the camera)
    # The ideal profile: this job checks the wires; the field profile's extra work per SYNC
    # (1.6x measured on the host) only adds to the guest's load (docs/vcan.md).
    # shellcheck disable=SC2086  # LIMITS: --set pairs, split on purpose
    "$BIN/firmware-sim" $LIMITS --bus vcan --sim-profile ideal --no-camera \
        > "$OUT/sim.out" 2> "$OUT/sim.err" &
    SIM=$!
    n=0
    until grep -q '^ready' "$OUT/sim.out" 2>/dev/null; do
        if ! kill -0 "$SIM" 2>/dev/null; then
            wait "$SIM"
            echo $? > "$OUT/sim.rc"
            echo "vcan_session: firmware-sim exited before it was ready" >&2
            return 1
        fi
        n=$((n + 1))
        if [ "$n" -gt $((READY_S * 10)) ]; then
            echo "vcan_session: firmware-sim not ready after $READY_S s" >&2
            kill -TERM "$SIM"
            wait "$SIM"
            return 1
        fi
        sleep 0.1
    done
    stamp sim_ready
}

phase_bench() {
    bench_motors=""
    for m in $MOTORS; do bench_motors="$bench_motors --motor $m"; done
    # shellcheck disable=SC2086  # LIMITS and node IDs, split on purpose
    "$BIN/rover-hil" $LIMITS bench --bus vcan $bench_motors --json \
        > "$OUT/bench.json" 2> "$OUT/bench.err"
    echo $? > "$OUT/bench.rc"
    stamp bench_done
}

phase_camera() {  # the vivid V4L2 device through V4L2Camera; VIDEO= the device, or empty
    VIDEO=""
    status=$(grep '^vivid ' "$VCAN_VM_SHARE/module-status" 2>/dev/null)
    if [ "$status" != "vivid ok" ]; then
        echo "vivid not loaded: ${status:-no status from the VM's init (tools/vcan-vm --module)}" \
            > "$OUT/camera.skip"
        stamp camera_done
        return 0
    fi
    "$BIN/python" tools/v4l2_check.py --width "$VIDEO_WIDTH" --height "$VIDEO_HEIGHT" \
        --fps "$VIDEO_FPS" --frames 30 --timeout "$CAMERA_S" \
        > "$OUT/camera.json" 2> "$OUT/camera.err"
    echo $? > "$OUT/camera.rc"
    # v4l2_check.py prints one JSON line whose first key is the device (no Python start here:
    # about a second at F 20).
    VIDEO=$(sed -n 's/^{"device": "\([^"]*\)".*/\1/p' "$OUT/camera.json" 2>/dev/null)
    stamp camera_done
}

phase_drive() {  # the hardware builder as on the rover: a plain socketcan profile, no link dir
    printf 'interface: socketcan\nchannel: vcan0\nbitrate: 1000000\n' > "$OUT/vcan0.yaml"
    set -- --set "sensors.gyro.port=$LINK/gyro" --set "sensors.inclinometer.port=$LINK/inclinometer"
    if [ -n "$VIDEO" ]; then
        set -- "$@" --set "sensors.camera.device=$VIDEO" \
            --set "sensors.camera.width_px=$VIDEO_WIDTH" \
            --set "sensors.camera.height_px=$VIDEO_HEIGHT" --set "sensors.camera.fps=$VIDEO_FPS"
        camera=""
    else
        camera="--no-camera"
    fi
    # Its length and its limits follow the guest's speed of this moment (tools/guest_speed.py
    # drive-s), never below DRIVE_S and the job's limits: the host's load may have grown since
    # F was measured.
    DRIVE_NOW=$("$BIN/python" tools/guest_speed.py drive-s "$HOST_S" "$DRIVE_S" --limits-to "$OUT") \
        || DRIVE_NOW=$DRIVE_S
    echo "$DRIVE_NOW" > "$OUT/drive_s.txt"
    DRIVE_LIMITS=$LIMITS
    if [ -s "$OUT/drive-limits.txt" ]; then
        DRIVE_LIMITS=$(sets_of "$OUT/drive-limits.txt")
    fi
    # shellcheck disable=SC2086  # DRIVE_LIMITS and $camera, split on purpose
    "$BIN/rover-hil" $DRIVE_LIMITS "$@" drive --bus "$OUT/vcan0.yaml" --realtime --duration "$DRIVE_NOW" \
        $camera --out "$OUT/run" > "$OUT/drive.out" 2> "$OUT/drive.err"
    echo $? > "$OUT/drive.rc"
    stamp drive_done
}

phase_stop_sim() {
    # Frames the kernel dropped (full receive buffers) would explain a lost SDO answer.
    { cat /proc/net/can/stats; ip -s link show vcan0; } > "$OUT/can-stats.txt" 2>&1
    kill -TERM "$SIM"
    wait "$SIM"
    echo $? > "$OUT/sim.rc"
    stamp end
}

stamp start
phase_speed || exit 3
phase_sim || exit 3
phase_bench
phase_camera
phase_drive
phase_stop_sim
[ "$(cat "$OUT/bench.rc")" = 0 ] && [ "$(cat "$OUT/drive.rc")" = 0 ]
