# What pilotcore reads and writes of the Stevens & Lewis F-16 FMU (docs/fmu.md): the FMU's own names and units.
# `pilot fmu build` copies this file beside the FMU it builds (<name>.mapping.yaml).
inputs:
  # A normalised command of 1 is `limit` in the FMU's unit; the book's sign conventions, as the FMU's.
  throttle: {variable: throttle, limit: 1.0}
  elevator: {variable: elevator_cmd_deg, limit: 25.0}
  aileron: {variable: aileron_cmd_deg, limit: 21.5}
  rudder: {variable: rudder_cmd_deg, limit: 30.0}
outputs:
  vt_fps: {variable: vt_fps, unit: ft/s}
  alpha_rad: {variable: alpha_deg, unit: deg}
  beta_rad: {variable: beta_deg, unit: deg}
  phi_rad: {variable: phi_deg, unit: deg}
  theta_rad: {variable: theta_deg, unit: deg}
  psi_rad: {variable: psi_deg, unit: deg}
  p_rps: {variable: p_dps, unit: deg/s}
  q_rps: {variable: q_dps, unit: deg/s}
  r_rps: {variable: r_dps, unit: deg/s}
  pn_ft: {variable: pn_ft, unit: ft}
  pe_ft: {variable: pe_ft, unit: ft}
  h_ft: {variable: h_ft, unit: ft}
  nz_g: {variable: nz_g, unit: g}
initial:
  vt_fps: {variable: init_vt_fps, unit: ft/s}
  h_ft: {variable: init_h_ft, unit: ft}
  alpha_rad: {variable: init_alpha_deg, unit: deg}
  beta_rad: {variable: init_beta_deg, unit: deg}
  phi_rad: {variable: init_phi_deg, unit: deg}
  theta_rad: {variable: init_theta_deg, unit: deg}
  psi_rad: {variable: init_psi_deg, unit: deg}
  p_rps: {variable: init_p_dps, unit: deg/s}
  q_rps: {variable: init_q_dps, unit: deg/s}
  r_rps: {variable: init_r_dps, unit: deg/s}
# One backend step is one fmi2DoStep of step_s (the FMU integrates it with RK4 steps of its own dt_s).
step_s: 0.01
# What a weight sweep scales: the weight and, by the same factor, the inertias.
mass:
  weight: weight_lbf
  inertias: [jx_slugft2, jy_slugft2, jz_slugft2, jxz_slugft2]
