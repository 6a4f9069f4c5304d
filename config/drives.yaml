# CANopen CiA 402 drives. Node IDs in the paper's wheel order (1 FL, 2 RL, 3 RR, 4 FR).
drive_node_ids: [1, 2, 3, 4]        # wheel drive motors, profile velocity
steer_node_ids: [5, 6, 7, 8]        # steering motors, profile position
encoder_counts_per_rev: 4096        # motor-side encoder counts per motor revolution
drive_gear_ratio: 100.0             # motor revolutions per wheel revolution
steer_gear_ratio: 100.0             # motor revolutions per steering revolution
heartbeat_producer_ms: 100          # 0x1017 on every drive
master_heartbeat_ms: 100            # the master's own heartbeat period
heartbeat_timeout_ms: 300           # 0x1016 on the drives / consumer timeout in the master
boot_timeout_s: 5.0
sdo_timeout_s: 0.5
