# Serial sensors and the downward camera. Ports are those of the field rig; the simulator
# substitutes its own ptys or in-process streams.
gyro:
  port: /dev/ttyUSB0
  baud: 115200
  rate_hz: 50.0
inclinometer:
  port: /dev/ttyUSB1
  baud: 19200           # a 50 Hz two-axis ASCII stream needs >= 19200 baud
  rate_hz: 50.0
camera:
  device: /dev/video0
  width_px: 320
  height_px: 240
  fps: 30.0
  mm_per_px: 0.2        # telecentric lens: constant scale
