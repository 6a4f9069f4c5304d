# Built-in simulator: python-can's in-process virtual bus.
interface: virtual
channel: rover-hil
bitrate: 1000000
