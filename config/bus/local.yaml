# Two processes (bridge and firmware-sim) on one machine whose kernel has no vcan: the
# `localbus` python-can interface (drivers/can_local.py), UDP on 127.0.0.1, each process's
# port announced in the channel's directory. Otherwise as vcan.yaml: firmware-sim links its
# serial ptys (gyro, inclinometer) and camera socket (camera.sock) into sim_link_dir.
interface: localbus
channel: /tmp/rover-hil-can
bitrate: 1000000
sim_link_dir: /tmp/rover-hil-sim-local
# Both processes share this machine's cores, as the built-in simulator shares the bridge's
# process (config/bus/sim.yaml): a loaded host delayed firmware-sim's heartbeats past 300 ms
# (node 7 at 308 ms, load 8-10, tests/test_can_local.py). Real drives are separate hardware;
# on this profile only, the consumer timeout (master and drives) is 1 s.
heartbeat_timeout_ms: 1000
