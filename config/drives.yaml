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
master_node_id: 127                 # the master's node ID: its heartbeat is COB-ID 0x700 + this
abort_connection_option: 3          # 0x6007 on master heartbeat loss: 0 none, 1 fault, 2 disable voltage, 3 quick stop
drive_mode: 3                       # 0x6060 of drive motors: 3 profile velocity, 9 cyclic synchronous velocity
steer_mode: 8                       # 0x6060 of steering motors: 8 cyclic synchronous position
drive_profile_accel_rad_s2: 10.0    # 0x6083 / 0x6084 profile acceleration / deceleration, wheel side [rad/s^2]
quick_stop_decel_rad_s2: 20.0       # 0x6085 quick stop deceleration, wheel side [rad/s^2]
state_timeout_s: 1.0                # CiA 402 state change must show in 0x6041 within this [s]
