# Two processes (bridge and firmware-sim) on a Linux virtual CAN device.
interface: socketcan
channel: vcan0
bitrate: 1000000
