# Every tunable number of the pipeline, one section per stage plus `aircraft`.
# Units are in the names. `pilotcore.stages.project.load_params` validates the whole file before anything runs.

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

  # Target: JSBSim's F-16 as a black box, surface commands through fcs/fbw-override (0: keep the model's).
  target:
    model: f16
    fbw_override: true
  # Updated target: the design changes the paper names, together (docs/adaptation.md; `pilot change-sweep` shows
  # where TL stops completing along them): heavier by 20 % of the f16's gross weight (20,630 lb: +4,126 lb on
  # the empty weight) with the empty-aircraft inertias scaled by 1.2, the CG 2.5 in aft, smaller control
  # surfaces (65 % of the elevator's and 45 % of the ailerons' deflection per unit command), and a 0.06 s lag in
  # series with the actuators.
  updated_target:
    model: f16
    fbw_override: true
    empty_weight_lbf: 21526.0
    ixx_slugft2: 11395.2
    iyy_slugft2: 66976.8
    izz_slugft2: 75720.0
    ixz_slugft2: -1178.4
    cg_aft_in: 2.5
    elevator_authority: 0.65
    aileron_authority: 0.45
    actuator_lag_s: 0.06

# Source airframe randomisation (docs/airframes.md): with `randomise`, each aircraft row of the sweep and of the
# C-DAgger / DAgger data-collection rollouts flies the source F-16 with its parameters scaled by factors drawn
# uniformly from these ranges, per trim (and per iteration); the NDI expert knows the drawn airframe, the learner
# sees only its usual inputs. The learner's own evaluation flies the source itself. Off: every row flies
# `aircraft.source`, bit for bit as without this section.
airframes:
  randomise: false
  seed: 0
  elevator_effectiveness: [0.5, 2.0]
  aileron_effectiveness: [0.5, 2.0]
  rudder_effectiveness: [0.5, 2.0]
  actuator_bandwidth: [0.5, 1.5]
  mass: [0.85, 1.2]
  inertia: [0.7, 1.4]
  xcg_shift_cbar: [-0.05, 0.05]

sim:
  dt_s: 0.01

sweep:
  # Quick profile: 3 x 3 trims spanning the paper's envelope sparsely. The paper's grid is vt 600..900 step 50
  # by 8 altitudes 10,000..20,000 ft (params-paper.yaml).
  grid:
    vt_fps: [600.0, 750.0, 900.0]
    h_ft: [10000.0, 15000.0, 20000.0]
  maneuvers: [split_s, chandelle]
  demo_vt_fps: 750.0
  demo_h_ft: 15000.0
  chunks: 2
  task_runner: threads
  dask_address: local

ndi:
  # Body-rate NDI on the source: nu = omega_dot_ref + kp (omega_ref - omega) + ki * integral.
  kp_p_rps: 8.0
  kp_q_rps: 8.0
  kp_r_rps: 6.0
  ki_p: 10.0
  ki_q: 10.0
  ki_r: 6.0
  fd_step_deg: 0.25

evaluate:
  sample_dt_s: 0.05
  pqr_deviation_limit_rps: 1.0
  # Every learned policy is also flown where it never trained: seeded random trims inside the paper's envelope,
  # and (on the source) starts at the demo trim with alpha +-2 deg, bank +-10 deg, P/Q/R +-0.1 rad/s perturbed.
  # The seed is the evaluation's own: every stage and every training seed is judged from the same starts.
  envelope_vt_fps: [600.0, 900.0]
  envelope_h_ft: [10000.0, 20000.0]
  off_grid_trims: 8
  perturbed_starts: 8
  seed: 2027

bench:
  batch_sizes: [1, 64, 1024, 4096, 16384]
  min_seconds: 1.0

demos:
  # Synthetic-pilot demonstrations on the target (datasets/demos); the first trim is the transfer demo.
  aircraft: target
  folder: datasets/demos
  maneuvers: [split_s, chandelle]
  vt_fps: [750.0, 650.0, 700.0]
  h_ft: [15000.0, 14000.0, 16000.0]
  seed: 2026
  sample_dt_s: 0.05
  min_samples: 100
  pilot:
    reaction_delay_s: 0.15
    neuromuscular_lag_s: 0.08
    tremor_std: 0.004
  compatibility:
    # The data-compatibility check on every demonstration read (flight-path reconstruction): P, Q, R against
    # the attitudes' rates, airspeed, alpha, beta and attitudes against the position and altitude rates, the
    # reconstructed normal load factor against nz_g. A channel is refused when its scale factor is off by more
    # than scale_tolerance (and 3 standard errors), its bias or time shift beyond these, or a check's residual
    # beyond max_residual_ratio of its signal.
    enabled: true
    scale_tolerance: 0.1
    max_rate_bias_rps: 0.02
    max_wind_fps: 150.0
    max_climb_bias_fps: 20.0
    max_load_factor_bias_g: 0.2
    max_time_shift_s: 0.12
    max_shift_scan_s: 1.0
    max_residual_ratio: 0.3
    min_cos_theta: 0.3
    smoothing_samples: 3

references:
  # P, Q, R and throttle references from each demo: zero-phase Gaussian smoothing, resampled to dt_s.
  smoothing_s: 0.1
  dt_s: 0.01

bc:
  # Quick profile: a small composite autoencoder (39,861 parameters). The paper's size (1,111,317 parameters,
  # 105,749 outside the LSTMs) is the default of PolicyArchitecture: encoder 256 x 2, decoder 128, head 256-128.
  architecture:
    window: 50
    encoder_hidden: 64
    encoder_layers: 1
    decoder_hidden: 32
    head_hidden: [64]
  epochs: 20
  batch_size: 64
  learning_rate: 0.002
  patience: 4
  reconstruction_weight: 1.0
  seed: 0
  bf16: false
  # One torch thread per maneuver process: the same on every machine (a fixed count is part of the portable
  # kernels), and what two maneuvers side by side on two cores get anyway.
  threads: 1

cdagger:
  # Confidence-DAgger (Algorithm 1). lambda = 1 when every axis tracks within c_g * max(|ref|, rate_floor_rps).
  # The most iterations per maneuver. stop_completion > 0: a maneuver stops sooner, once the learner alone completes
  # that share of the grid and an iteration gains nothing on the best before it (docs/pipeline.md). 0 here: the
  # Split-S needs all 8, and the Chandelle's stop at 6 would save no wall time beside it.
  iterations: 8
  stop_completion: 0.0
  epsilon_pqr_rps: 0.001
  gain_candidates: [0.1, 0.2, 0.35, 0.5, 0.75, 1.0]
  rate_floor_rps: 0.05
  epochs_per_iteration: 20
  # Retrain on at most this many windows of the aggregate per iteration (fresh seeded draw; 0: all). 6,000 took
  # the Split-S to every grid, off-grid and perturbed start in 2 of 2 seeds where 3,000 left 12-25 % (measured).
  max_train_windows: 6000
  learning_rate: 0.0005
  # Plain DAgger baseline (stage dagger): the expert flies with probability dagger_beta ** (k - 1).
  dagger_beta: 0.5
  seed: 0
  # X_stable must hold the expert's own flights over the grid (the stage checks it): at 900 ft/s the Split-S's
  # inverted push reaches -4.3 g.
  stable:
    alpha_min_deg: -15.0
    alpha_max_deg: 30.0
    nz_min_g: -5.0
    nz_max_g: 9.0
    max_p_rps: 4.0
    max_q_rps: 2.0
    max_r_rps: 1.0
    min_h_ft: 1000.0
    min_vt_fps: 250.0

tl:
  # Transfer learning (the paper's table): LSTMs frozen, the rest fine-tuned on ONE target demo (750/15,000).
  source_stage: cdagger
  learning_rate: 0.00005
  batch_size: 64
  epochs: 2000
  patience: 200
  validation_fraction: 0.15
  # The same architecture trained from scratch on the one demo (all layers), for comparison.
  scratch_learning_rate: 0.002
  scratch_epochs: 300
  scratch_patience: 30
  # Weight increases (fraction of the target's 20,630 lb; inertias scaled alike) the TL policy is flown at.
  weight_sweep: [0.0, 0.1, 0.2, 0.3, 0.4]
  seed: 0
  # For a different airframe (docs/airframes.md, measured on four jets): output (or tied) scales and offsets each
  # command channel at adapter_learning_rate; top unfreezes the encoder's top LSTM layer, held near the source by
  # unfreeze_penalty; flight fits the whole demo and keeps the epoch that completes the most of flight_trims
  # validation trims of the target (flown every flight_every epochs, epoch 0 the source policy itself).
  adapter: none
  adapter_learning_rate: 0.003
  unfreeze: none
  unfreeze_penalty: 1.0
  stop_on: tail
  flight_every: 10
  flight_patience: 20
  flight_trims: 4
  flight_seed: 13

adapt:
  # Residual TD3 (the paper's table): A = A_TL + C_RL * A_RL on the updated target, trained in simulation only.
  # What each setting beyond the paper's bought, measured: docs/adaptation.md (`pilot bench adapt`).
  aircraft: updated_target
  env:
    # Used as given only when c_rl_per_deviation is 0.
    c_rl: 0.1
    pqr_deviation_limit_rps: 1.0
    period_s: 0.05
    # 0: the paper's observation; above 0 it also holds the integrated rate errors (rad) over this.
    integral_scale_rad: 0.0
    # completion: the attitude as the gravity vector, the attitude and heading errors against what the
    # reference rates give from the start, C_RL; paper: the paper's observation and reward (docs/adaptation.md).
    observation: completion
    reward: completion
    attitude_weight: 1.0
    terminal_weight: 2.0
    attitude_scale_rad: 0.5
  # C_RL by the paper's rule, a larger change a larger C_RL: clip(c_rl_per_deviation x D, c_rl_min, 1), D the
  # measured deviation of the updated target's rate response from the target's.
  c_rl_per_deviation: 1.6
  c_rl_min: 0.05
  # shortfall: C_RL = clip(u x D / (1 - D), c_rl_min, 1), u the TL policy's largest surface excursion from trim
  # on the target: the command a response (1 - D) as large lacks. slope: the rule above.
  c_rl_rule: shortfall
  # Each training episode: a design of train_change (0 the target, 1 the updated target; below 0.5 C_RL is
  # small and TL completes alone), a trim in the box,
  # perturbed with probability perturbed_fraction; the actor kept is chosen on validation_starts seeded starts.
  train_change: [0.5, 0.625, 0.75, 0.875, 1.0]
  train_vt_fps: [650.0, 850.0]
  train_h_ft: [12000.0, 18000.0]
  perturbed_fraction: 0.25
  validation_starts: 12
  validation_on_updated: true
  validation_seed: 31
  # whole: the environments restart together only at multiples of the reference's length.
  restart: whole
  timesteps: 40000
  # A maneuver's own budget (0: timesteps): at 40,000 steps TL + TD3 completed >= 90 % of the test starts in 3 of 5
  # Chandelle seeds (4 of 5 at 80,000) and in 4 of 5 Split-S seeds at 1.74x TL's nominal PQR-MSE (median), at
  # 80,000 in 5 of 5 at 1.18x (docs/adaptation.md).
  maneuver_timesteps:
    split_s: 80000
    chandelle: 80000
  # 8 aircraft side by side in one process, a quarter of a gradient step per environment step.
  n_envs: 8
  updates_per_step: 0.25
  # The first warmup_steps only fill the replay buffer, flown by TL + the zero residual + noise (no random
  # actions); the critic learns alone first (the residual stays 0); every eval_every steps TL + the residual is
  # flown through the evaluator and the best is kept (step 0 = TL alone).
  warmup_steps: 800
  critic_only_updates: 500
  eval_every: 2000
  # Weight of the squared residual in the actor's loss: without it the actor left zero and never scored better
  # again (measured).
  residual_penalty: 0.3
  layer_norm_critic: false
  learning_rate: 0.0001
  # A 10 s horizon (1 / (1 - gamma) steps of 0.05 s): the last 10 s decide the exit bank and heading.
  gamma: 0.995
  # Rewards of 10 steps (0.5 s) summed into each critic target: the reference's end reaches the critic sooner.
  n_step: 10
  batch_size: 128
  tau: 0.05
  policy_delay: 8
  target_update_interval: 4
  noise_std: 0.1
  noise_decay: 0.00001
  noise_theta: 0.15
  net_arch: [256, 256]
  buffer_size: 200000
  # TD3 from scratch (no base policy) at the same budget, with full authority.
  scratch_c_rl: 1.0
  # Sizes of the design change TL and TL + TD3 are flown at (0: the target, 1: the updated target).
  change_sweep: [0.0, 0.25, 0.5, 0.75, 1.0]
  seed: 0
  # One torch thread: the nets are small, and two threads were no faster (and much slower beside another job).
  threads: 1
