# Two processes (bridge and firmware-sim) on a Linux virtual CAN device.
interface: socketcan
channel: vcan0
bitrate: 1000000
# firmware-sim links its serial ptys (gyro, inclinometer) and camera socket (camera.sock) here.
sim_link_dir: /tmp/rover-hil-sim
