# Two processes (bridge and firmware-sim) on one machine whose kernel has no vcan: the
# `localbus` python-can interface (drivers/can_local.py), UDP on 127.0.0.1, each process's
# port announced in the channel's directory. Otherwise as vcan.yaml: firmware-sim links its
# serial ptys (gyro, inclinometer) and camera socket (camera.sock) into sim_link_dir.
interface: localbus
channel: /tmp/rover-hil-can
bitrate: 1000000
sim_link_dir: /tmp/rover-hil-sim-local
