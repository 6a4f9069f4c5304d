# Two processes (bridge and firmware-sim) on one machine whose kernel has no vcan: the
# `unixsock` python-can interface (drivers/can_unix.py), one Unix datagram socket per process
# in the channel's directory. Otherwise as vcan.yaml: firmware-sim links its serial ptys
# (gyro, inclinometer) and camera socket (camera.sock) into sim_link_dir.
interface: unixsock
channel: /tmp/rover-hil-can
bitrate: 1000000
sim_link_dir: /tmp/rover-hil-sim-unix
