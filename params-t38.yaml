# The T-38 profile, an overlay on params.yaml: the target is JSBSim's T-38 Talon, a different airframe from the
# source F-16 (a trainer: about half the F-16's weight, a quarter of its pitch response per unit stick, two J85
# engines), as the paper's target is a different aircraft from its source. Its demonstrations are flown by the
# synthetic pilot, which feels the airframe out first (datasets/demos-t38, recorded with
# `pilot demos record-set --profile params-t38.yaml`); transfer learning adapts the F-16 source policy to it from
# one of them. `make pipeline-t38` runs it as a DVC experiment; params.yaml is never rewritten.
aircraft:
  # A conventional flight-control system: the normalised commands go through the model's own stick-to-surface
  # path (pitch feel scheduled on dynamic pressure, trim tabs folded into the commands at the trim).
  target:
    model: T38
    fbw_override: false
  # The updated target: the same kinds of change as the F-16's (smaller surfaces, slower actuators, CG aft) on the
  # T-38, with its own mass properties.
  updated_target:
    model: T38
    fbw_override: false
    empty_weight_lbf: 0.0
    ixx_slugft2: 0.0
    iyy_slugft2: 0.0
    izz_slugft2: 0.0
    ixz_slugft2: 0.0
    cg_aft_in: 2.5
    elevator_authority: 0.65
    aileron_authority: 0.45
    actuator_lag_s: 0.06

demos:
  folder: datasets/demos-t38

# The T-38 pulls through a Split-S slowly and loses about 10,600 ft doing it (the F-16 6,500): replicated from
# 10,000 ft the NDI expert would fly into the ground (the C-DAgger stage refuses such a grid), so the grid and the
# envelope start at 15,000 ft.
sweep:
  grid:
    h_ft: [15000.0, 17500.0, 20000.0]
evaluate:
  envelope_h_ft: [15000.0, 20000.0]
# Replicated by the NDI expert at 900 ft/s, the T-38's Split-S pushes to -5.02 g: X_stable must hold it.
cdagger:
  stable:
    nz_min_g: -6.0
