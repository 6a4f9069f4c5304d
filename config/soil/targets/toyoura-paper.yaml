# Fit targets for the `toyoura` soil, read off Ishigami, Nagatani, Yoshida (2009).
# Each target has the uncertainty (sigma) with which we can read it from the paper; the fit
# minimises sum(((model - target) / sigma)^2). Used by:
#   rover-hil soil fit --targets config/soil/targets/toyoura-paper.yaml --base toyoura-table1 \
#       --params kx_m,ky_m --name toyoura --out config/soil/toyoura.yaml
description: Toyoura sand as reported by the paper's Fig. 4, text of section 3.2.2 and Tables 2/3
force_points:
  # Fig. 4 (load 29.8 N, Table 1 soil): thrust axis spans about -15..+10 N, cornering 0..14 N.
  # We read the extreme curves' ends; sigma 2.5 N because only the axis range is certain.
  - {what: "Fig. 4a max thrust (s=1, beta=0)", load_n: 29.8, slip_ratio: 1.0, slip_angle_deg: 0.0, quantity: thrust, value_n: 10.0, sigma_n: 2.5}
  - {what: "Fig. 4a min thrust (s=0, beta=28)", load_n: 29.8, slip_ratio: 0.0, slip_angle_deg: 28.0, quantity: thrust, value_n: -15.0, sigma_n: 2.5}
  - {what: "Fig. 4b max cornering (s=0, beta=28)", load_n: 29.8, slip_ratio: 0.0, slip_angle_deg: 28.0, quantity: cornering, value_n: 14.0, sigma_n: 2.5}
thrust_zero:
  # Section 3.2.2 on Fig. 5 (29.8 N): "the slip ratio must exceed 0.6 in order to generate
  # positive thrust force" for the 8-12 deg curves; section 4: measured slip ratio ~0.5 on 10 deg.
  - {what: "text: thrust turns positive at s ~0.6 (beta 10 deg)", load_n: 29.8, slip_angle_deg: 10.0, slip_ratio: 0.6, sigma: 0.1}
steering:
  # Tables 2 and 3: the paper's own normal loads and required cornering forces, and the
  # steering angle derived from its diagram. sigma 1.5 deg (the figures' resolution).
  - {what: "Table 2 wheel 1", load_n: 29.8, required_cornering_n: 2.8, steering_deg: 6.7, sigma_deg: 1.5}
  - {what: "Table 2 wheel 2", load_n: 29.8, required_cornering_n: 2.4, steering_deg: 7.0, sigma_deg: 1.5}
  - {what: "Table 2 wheel 3", load_n: 37.1, required_cornering_n: 2.9, steering_deg: 7.0, sigma_deg: 1.5}
  - {what: "Table 2 wheel 4", load_n: 35.9, required_cornering_n: 3.4, steering_deg: 6.7, sigma_deg: 1.5}
  - {what: "Table 3 wheel 1", load_n: 25.3, required_cornering_n: 4.8, steering_deg: 18.9, sigma_deg: 1.5}
  - {what: "Table 3 wheel 2", load_n: 26.1, required_cornering_n: 4.1, steering_deg: 19.5, sigma_deg: 1.5}
  - {what: "Table 3 wheel 3", load_n: 41.0, required_cornering_n: 6.4, steering_deg: 19.5, sigma_deg: 1.5}
  - {what: "Table 3 wheel 4", load_n: 39.4, required_cornering_n: 7.5, steering_deg: 18.9, sigma_deg: 1.5}
