# The simulator (firmware_sim): the plant's "truth", separate from what the controller believes.
# Two profiles (docs/simulator.md, "Profiles"): `ideal` is the reference simulator (the plant
# is the controller's own wheel model, the sensors near perfect; fixed bit for bit by
# tests/golden/ideal_reference.json); `field` adds everything in `field:` below, in which a
# field differs from the controller's model. `rover-hil drive --sim-profile` chooses.
profile: field
plant:
  soil: toyoura         # soil the simulated sand actually has (config/soil/NAME.yaml)
  step_s: 0.005         # integration step (<= 5 ms)
  slope_deg: 10.0       # default slope for the built-in simulator
  # Plant numerics (firmware_sim/plant.py, docs/simulator.md "Plant"):
  force_low_speed_m_s: 1.0e-4   # wheel forces ramp to zero below this slip/travel speed [m/s]
  newton_tolerance: 0.02        # accept an implicit step once wheel velocity changes < this x wheel speed [-]
  newton_max_iterations: 8      # Newton iterations per substep at most
seed: 0
sensors:                # emulated serial sensors (firmware_sim/serial_sensors.py)
  serial_pace_quantum_s: 0.001  # real time: bytes leave at the baud rate, in bursts at most this far apart (a USB adapter's)
  serial_line: inprocess        # built-in simulator's lines: inprocess (inprocess://, a chunk per write) or loop (pyserial loop://, a queue per byte)
  gyro:                 # vibrating-structure yaw gyro, ADXRS450-class figures
    bias_deg_s: 0.05                        # turn-on bias of this unit [deg/s]
    bias_drift_deg_s_per_sqrt_s: 0.002      # bias random walk [deg/s per sqrt(s)]
    noise_density_deg_s_per_sqrt_hz: 0.015  # rate white noise (angle random walk) [deg/s/sqrt(Hz)]
    range_deg_s: 300.0                      # measuring range; beyond it the frame says saturated
  inclinometer:         # dual-axis MEMS inclinometer
    noise_deg: 0.01                         # white noise per sample, each axis [deg, 1 sigma]
    resolution_deg: 0.001                   # output quantisation [deg] (wire field limit 0.001)
camera:                 # simulated downward telecentric camera (firmware_sim/camera.py)
  texture_seed: 0       # sand texture; same seed, same sand
  tile_px: 512          # texture generated per tile from (seed, tile index), cached
  fine_sigma_px: 0.8    # sand grains: white noise blurred at three scales [texture px]
  fine_weight: 1.0
  medium_sigma_px: 2.5
  medium_weight: 0.7
  coarse_sigma_px: 8.0
  coarse_weight: 0.5
  mean_dn: 128.0        # mean grey level [DN of 255]
  contrast_dn: 40.0     # texture standard deviation [DN]
  noise_dn: 2.0         # sensor read noise [DN, 1 sigma]
  exposure_s: 0.004     # motion blur length = body speed * exposure
  low_texture_contrast: 0.03  # low-texture fault: texture contrast scaled by this
  low_texture_blur_px: 8.0    # ... and blurred with this sigma (smooth crust)
  socket_path: /tmp/rover-hil-camera.sock  # Unix socket of the frame server
motors:                 # emulated CiA 402 drives (firmware_sim/drives.py): physical abilities
  drive_accel_max_rad_s2: 30.0   # fastest ramp the drive's velocity loop can do, wheel side [rad/s^2]
  watchdog_period_s: 0.005       # the firmwares' master-heartbeat check: detection latency <= this
  watchdog_stall_credit_s: 0.02  # a check later than this is the emulation's own stall: credited
  drive_torque_max_nm: 4.0       # motor current limit x gear ratio, wheel side [N m]
  drive_inertia_kg_m2: 0.004     # wheel + gear + rotor inertia reflected to the wheel [kg m^2]
  drive_velocity_tau_s: 0.01     # velocity loop time constant [s]
  steer_rate_max_deg_s: null     # steering slew limit [deg/s]; null: rover.limits.steering_rate_max_deg_s
  steer_position_tau_s: 0.02     # steering position loop time constant [s]

# ---------------------------------------------------------------------------------------------
# Ground truth as the paper measured it (both profiles): a stereo motion-capture camera
# (CyVerse Stereo Labeling Camera, paper section 4.1) watching two reflectors on the rover.
# Drawn from its own seeded stream: it never changes what the rover does.
mocap:
  accuracy_m: 0.01            # paper 4.1 "horizontal accuracy of 0.01 m", read as the rms
                              #   horizontal error of one reflector (0.0071 m per axis)
  rate_hz: 30.0               # assumption: video frame rate (the paper gives none)
  reflector_baseline_m: 0.4   # assumption: front and rear reflector near the body ends
                              #   (wheelbase 0.44 m); heading = direction rear -> front

# ---------------------------------------------------------------------------------------------
# The field profile: not the controller's model. Chosen from specifications and stated
# assumptions BEFORE any field run was looked at; nothing here was tuned to a result
# (docs/simulator.md "Profiles" has the reasoning; docs/control.md the figures it gives).
# Every random element is drawn once per seed (sim.seed) from its own stream.
field:
  # The sand's nominal soil. The controller believes `toyoura` (Table 1 with kx, ky fitted to
  # the paper's figures, +-0.0030 / +-0.0036 m one standard error). The real bed differs the
  # way the paper reports (section 4.3: the diagram's steering was larger than needed, i.e. the
  # sand holds better than the model): `toyoura-dense` has kx, ky x 0.75, about one standard
  # error of that fit. (Known beforehand: the ideal profile on this sand puts feed-forward
  # 0.14 m off at 10 deg; it was not chosen for that figure and not adjusted after it.)
  soil: toyoura-dense
  soil_field:                 # packing z(x, y): Gaussian random field, unit sd, squared-
                              # exponential covariance exp(-r^2 / (2 L^2)); z > 0 denser
    correlation_length_m: 0.2         # assumption: the scale of levelling strokes, ~2 wheel diameters
    friction_angle_deg_per_sigma: 1.0 # assumption: a bed prepared to one density varies by
                                      #   ~10 % of Toyoura's ~10 deg loose-to-dense range
    kphi_per_sigma: 0.10              # log change per sigma; assumption, sinkage modulus
    density_per_sigma: 0.02           # log change per sigma; assumption (+-2 % bulk density)
    kx_per_sigma: -0.15               # log change per sigma; denser = stiffer shear; 15 %, below
    ky_per_sigma: -0.15               #   the fit's 23 % / 27 % uncertainty (which also holds
                                      #   the model's own inadequacy): assumption
    table_levels_sigma: 3.0           # numerics: force tables at z = -3 .. +3 ...
    table_step_sigma: 1.0             #   ... every 1 sigma, interpolated linearly in z
  terrain:                    # surface height about the nominal slope plane, two Gaussian fields
    undulation_rms_m: 0.003   # assumption: a hand-levelled bed (straight edge): a few mm
    undulation_length_m: 0.25 # assumption: ~ the rover's tread and wheelbase
    roughness_rms_m: 0.001    # assumption: rake marks and ripples
    roughness_length_m: 0.02  # assumption: ~ a lug pitch
  wheels:
    lug_engagement: 0.5          # r_eff = r + 0.5 x 5 mm lugs = 57.5 mm: assumption, between
                                 #   the rim (55 mm) and the lug tips (60 mm)
    steering_offset_sd_deg: 0.5  # zero offset of each steering axis: assumption, zeroed by eye
    steering_backlash_deg: 0.7   # gear play at the output: planetary-gearhead catalogue class
    drive_backlash_deg: 0.7      #   (0.7-1 deg average no-load backlash; not a measured part)
    dig_in_contact_lengths: 1.0  # start-up dig-in: each wheel bulldozes the front wall of its
                                 #   static rut (Hegedus, the model's own formula, wall height =
                                 #   static sinkage), fading over this many contact lengths
  camera:
    scale_error_sd: 0.01       # true / configured mm per px - 1: paper 6.1, VO "travel distance
                               #   within a few percent" taken as ~3 sigma
    mount_yaw_sd_deg: 0.5      # camera rotated about its optical axis: assumption, hand mount
    resolution_mm: 1.0         # paper 6.1 "1.0 mm resolution", read as the optics' point-spread
                               #   FWHM on the ground (Gaussian, sigma = FWHM / 2.355)
    numerical_aperture: 0.01   # object-side NA of a telecentric lens of this field (typ.
                               #   0.01-0.03): defocus blur circle 2 NA |height error|
    vignetting: 0.2            # assumption: illumination 20 % lower in the image corners
    gain_flicker_sd: 0.02      # assumption: per-frame illumination gain, lab lights + shading
    contrast_sd: 0.2           # assumption: texture contrast varies +-20 % over the bed ...
    contrast_length_m: 0.1     #   ... on this scale (moisture, grain-size patches)
  gyro:                        # vibrating-structure (MEMS Coriolis) rate gyro
    part: Analog Devices ADXRS450 (data sheet Rev. C)
    turn_on_bias_sd_deg_s: 0.005        # residual after zeroing at rest before the run (the
                                        #   data sheet's null accuracy is +-3 deg/s): ARW /
                                        #   sqrt(10 s of zeroing) = 0.0047: assumption on 10 s
    bias_instability_deg_s: 0.0069      # data sheet: 25 deg/h null offset stability
    bias_correlation_time_s: 100.0      # assumption: the Allan minimum of this class, ~100 s
    noise_density_deg_s_per_sqrt_hz: 0.015  # data sheet: rate noise density (angle random walk)
    scale_factor_sd: 0.01               # data sheet: sensitivity tolerance +-3 %, taken as 3 sigma
    range_deg_s: 300.0                  # data sheet: +-300 deg/s
  inclinometer:                # dual-axis MEMS inclinometer (an accelerometer: it also reads
                               # the body's acceleration as tilt, a / g rad)
    part: Murata (VTI) SCA100T class
    noise_deg: 0.005           # assumption, twice the resolution
    resolution_deg: 0.0025     # data sheet class: 0.0025 deg
    time_constant_s: 0.02      # data sheet class: -3 dB at 8 Hz, 1 / (2 pi 8 Hz)
    offset_sd_deg: 0.05        # assumption: zero offset left after mounting calibration
