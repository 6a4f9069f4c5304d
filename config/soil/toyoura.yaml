# Soil 'toyoura', WRITTEN BY `rover-hil soil fit` (do not edit by hand: re-run it).
# Base: toyoura-table1; fitted: kx_m, ky_m; see `fit` below for targets,
# method and residuals, and docs/terramechanics.md for why this soil exists.
name: toyoura
cohesion_pa: 0.0
friction_angle_deg: 38.0
kc: 0.0
kphi: 1203.54
density_kg_m3: 1490.0
n: 1.703
kx_m: 0.0133476
ky_m: 0.0130309
a0: 0.4
a1: 0.15
sinkage_ratio_lambda: 0.0
kx_per_rad: 0.0
ky_per_rad: 0.0
fit:
  fitted_to:
    targets: config/soil/targets/toyoura-paper.yaml
    description: Toyoura sand as reported by the paper's Fig. 4, text of section 3.2.2 and Tables 2/3
  base_soil: toyoura-table1
  method: scipy.optimize.least_squares (trf) over log(parameters); residual = (model - target) / sigma;
    uncertainty from (J^T J)^-1 x chi2/dof
  parameters:
    kx_m:
      value: 0.01334761101798643
      sigma: 0.003024986253220378
    ky_m:
      value: 0.013030917817516013
      sigma: 0.0035601358675848662
  chi2: 43.8987
  dof: 10
  converged: true
  date: '2026-12-12'
  residuals:
  - what: Fig. 4a max thrust (s=1, beta=0)
    target: 10.0
    model: 4.9201
    sigma: 2.5
    unit: N
    residual_over_sigma: -2.032
  - what: Fig. 4a min thrust (s=0, beta=28)
    target: -15.0
    model: -10.5986
    sigma: 2.5
    unit: N
    residual_over_sigma: 1.761
  - what: Fig. 4b max cornering (s=0, beta=28)
    target: 14.0
    model: 8.1017
    sigma: 2.5
    unit: N
    residual_over_sigma: -2.359
  - what: 'text: thrust turns positive at s ~0.6 (beta 10 deg)'
    target: 0.6
    model: 0.3529
    sigma: 0.1
    unit: '-'
    residual_over_sigma: -2.471
  - what: Table 2 wheel 1
    target: 6.7
    model: 7.7414
    sigma: 1.5
    unit: deg
    residual_over_sigma: 0.694
  - what: Table 2 wheel 2
    target: 7.0
    model: 6.4059
    sigma: 1.5
    unit: deg
    residual_over_sigma: -0.396
  - what: Table 2 wheel 3
    target: 7.0
    model: 5.8876
    sigma: 1.5
    unit: deg
    residual_over_sigma: -0.742
  - what: Table 2 wheel 4
    target: 6.7
    model: 7.5056
    sigma: 1.5
    unit: deg
    residual_over_sigma: 0.537
  - what: Table 3 wheel 1
    target: 18.9
    model: 22.0062
    sigma: 1.5
    unit: deg
    residual_over_sigma: 2.071
  - what: Table 3 wheel 2
    target: 19.5
    model: 15.8043
    sigma: 1.5
    unit: deg
    residual_over_sigma: -2.464
  - what: Table 3 wheel 3
    target: 19.5
    model: 14.2268
    sigma: 1.5
    unit: deg
    residual_over_sigma: -3.515
  - what: Table 3 wheel 4
    target: 18.9
    model: 20.2444
    sigma: 1.5
    unit: deg
    residual_over_sigma: 0.896
