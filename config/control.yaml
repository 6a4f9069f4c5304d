# Control law constants (paper section 5, Table 5) and loop rates (paper section 6.1).
gains:                  # eqs 15-16
  k1: 100.0             # lateral error [1/m^2]: path following, front pair
  k2: 2.0               # heading error, front pair [1/m]
  k3: 0.2               # heading error rate, front pair [s/m]
  k4: 0.05              # vehicle slip angle, rear pair [1/s]
  k5: 2.0               # heading error, rear pair [1/m]
  k6: 0.2               # heading error rate, rear pair [s/m]
reference:
  speed_m_s: 0.02       # vd
  slip_ratio: 0.3       # s_ref of eq 26; the paper does not print its value: our choice
baseline:               # the paper's no-control case
  wheel_rate_rad_s: 0.3
loops:
  sensor_hz: 50.0
  control_hz: 5.0
model:
  soil: toyoura         # soil the controller believes (config/soil/NAME.yaml)
