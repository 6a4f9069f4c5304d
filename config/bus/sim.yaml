# Built-in simulator: the in-process python-can interface `inprocess` (drivers/can_inprocess.py,
# registered through python-can's can.interface entry point): every frame is copied once and
# shared read-only by its receivers. python-can's `virtual` works too (a deep copy per
# receiver, about 5x the delivery cost: docs/PERFORMANCE.md).
interface: inprocess
channel: rover-hil
bitrate: 1000000
# The built-in simulator's drives live in the bridge's own Python process: their heartbeat
# timers share one interpreter (and its GIL) with the bridge and the plant, and on a loaded
# 2-core machine they were measured starved for 300-400 ms while the bridge ran flat out in
# lockstep. Real drives are separate hardware; on this profile only, the consumer timeout
# (master and drives) is 1 s instead of drives.yaml's 300 ms. docs/safety.md says so.
# (It matters in real time only: lockstep runs produce and supervise heartbeats on simulated
# time, where nothing starves.)
heartbeat_timeout_ms: 1000
