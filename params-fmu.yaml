# The FMU profile, an overlay on params.yaml: the target is an FMU, the way an industrial user's aircraft model
# arrives (FMI 2.0 co-simulation, driven only through its inputs and outputs; docs/fmu.md). Here it is the
# Stevens & Lewis F-16 compiled from infra/fmu/f16 by the pipeline's fmu stage. Its demonstrations are flown on it
# by the synthetic pilot (datasets/demos-fmu, recorded with `pilot demos record-set --profile params-fmu.yaml`
# after `pilot fmu build`); `make pipeline-fmu` runs it as a DVC experiment; params.yaml is never rewritten.
aircraft:
  target:
    model: fmu:build/fmu/f16.fmu
    fbw_override: false
  # The updated target: the same kinds of change as the JSBSim F-16's, as the FMU's own parameters (20 % heavier
  # with the inertias scaled alike, the CG 2.5 in = 0.0184 of the chord aft) and the backend's (smaller surfaces, a
  # slower actuator).
  updated_target:
    model: fmu:build/fmu/f16.fmu
    fbw_override: false
    empty_weight_lbf: 0.0
    ixx_slugft2: 0.0
    iyy_slugft2: 0.0
    izz_slugft2: 0.0
    ixz_slugft2: 0.0
    cg_aft_in: 0.0
    parameters:
      weight_lbf: 24588.535
      jx_slugft2: 11395.2
      jy_slugft2: 66976.8
      jz_slugft2: 75720.0
      jxz_slugft2: 1178.4
      xcg_cbar: 0.3684
    elevator_authority: 0.65
    aileron_authority: 0.45
    actuator_lag_s: 0.06

demos:
  folder: datasets/demos-fmu

cdagger:
  # X_stable must hold the expert's own flights over the grid (the stage checks it): along the references of these
  # demonstrations the Split-S's inverted push reaches -7.7 g at 900 ft/s / 10,000 ft (-5.9 g at the demo trim).
  stable:
    nz_min_g: -8.0
