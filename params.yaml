# Every tunable number of the pipeline, one section per stage plus `aircraft`.
# Units are in the names. `pilotcore.config.load_params` validates the whole file before anything runs.

aircraft:
  # Source aircraft: Stevens & Lewis F-16 (Appendix A, NASA TP-1538 data).
  source:
    name: f16
    weight_lbf: 20490.446
    g_fps2: 32.17
    jx_slugft2: 9496.0
    jy_slugft2: 55814.0
    jz_slugft2: 63100.0
    jxz_slugft2: 982.0
    wing_area_ft2: 300.0
    span_ft: 30.0
    cbar_ft: 11.32
    xcg_ref_cbar: 0.35
    xcg_cbar: 0.35
    engine_momentum_slugft2ps: 160.0
    thrust_scale: 1.0
    actuator_bandwidth_rps: 20.2
    elevator_limit_deg: 25.0
    aileron_limit_deg: 21.5
    rudder_limit_deg: 30.0
    elevator_rate_limit_dps: 60.0
    aileron_rate_limit_dps: 80.0
    rudder_rate_limit_dps: 120.0

sim:
  dt_s: 0.01

sweep:
  # Quick profile: 3 x 2 trims. The paper's grid is vt 600..900 step 50 by 8 altitudes 10,000..20,000 ft.
  grid:
    vt_fps: [700.0, 750.0, 800.0]
    h_ft: [12500.0, 15000.0]

bench:
  batch_sizes: [1, 64, 1024, 4096, 16384]
  min_seconds: 1.0
