# The rover's real CAN bus.
interface: socketcan
channel: can0
bitrate: 1000000
