# The simulator (firmware_sim): the plant's "truth", separate from what the controller believes.
plant:
  soil: toyoura         # soil the simulated sand actually has (config/soil/NAME.yaml)
  step_s: 0.005         # integration step (<= 5 ms)
  slope_deg: 10.0       # default slope for the built-in simulator
seed: 0
