# A deliberately different sand for model-mismatch runs (the paper's "model error"): the
# fitted 'toyoura' with stiffer shear response (kx, ky x 0.75), as a denser-packed bed of the
# same sand would have. Not a measured soil: a test case, named as such. At 10 deg the
# diagram derives about 10-11 deg of steering on it where 'toyoura' derives 17-19 deg.
# Use it as the simulator's truth while the controller believes 'toyoura':
#   rover-hil drive --mode merged --sim-soil toyoura-dense
name: toyoura-dense
cohesion_pa: 0.0
friction_angle_deg: 38.0
kc: 0.0
kphi: 1203.54
density_kg_m3: 1490.0
n: 1.703
kx_m: 0.0100107
ky_m: 0.00977318
a0: 0.4
a1: 0.15
sinkage_ratio_lambda: 0.0
