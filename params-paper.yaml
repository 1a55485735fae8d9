# The paper profile: the paper's 7 x 8 trim grid, the paper-sized policy (1.1 M parameters), training budgets
# sized to run end to end in about 90 minutes on 2 CPU cores (the paper's own budgets would take hours here).
# Run with `make pipeline-paper` (it swaps this file in for params.yaml, runs dvc repro, and swaps params.yaml
# back). A key not set here takes its config dataclass's default, not params.yaml's value.
aircraft:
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
  target:
    model: f16
    fbw_override: true
  updated_target:
    model: f16
    fbw_override: true
    empty_weight_lbf: 21526.0
    ixx_slugft2: 11395.2
    iyy_slugft2: 66976.8
    izz_slugft2: 75720.0
    ixz_slugft2: -1178.4
sim:
  dt_s: 0.01
sweep:
  grid:
    vt_fps:
    - 600.0
    - 650.0
    - 700.0
    - 750.0
    - 800.0
    - 850.0
    - 900.0
    h_ft:
    - 10000.0
    - 11428.6
    - 12857.1
    - 14285.7
    - 15714.3
    - 17142.9
    - 18571.4
    - 20000.0
  maneuvers:
  - split_s
  - chandelle
  demo_vt_fps: 750.0
  demo_h_ft: 15000.0
  chunks: 8
  task_runner: threads
  dask_address: local
ndi:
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
bench:
  batch_sizes:
  - 1
  - 64
  - 1024
  - 4096
  - 16384
  min_seconds: 1.0
demos:
  aircraft: target
  maneuvers:
  - split_s
  - chandelle
  vt_fps:
  - 750.0
  - 650.0
  - 700.0
  h_ft:
  - 15000.0
  - 14000.0
  - 16000.0
  seed: 2026
  sample_dt_s: 0.05
  min_samples: 100
  pilot:
    reaction_delay_s: 0.15
    neuromuscular_lag_s: 0.08
    tremor_std: 0.004
references:
  smoothing_s: 0.1
  dt_s: 0.01
bc:
  architecture:
    window: 50
    encoder_hidden: 256
    encoder_layers: 2
    decoder_hidden: 128
    head_hidden:
    - 256
    - 128
  # Training budgets are sized to the 90-minute goal on 2 CPU cores from measured rates (561 windows/s for this
  # model with bfloat16 autocast): BC 8 epochs (about 12 min for both maneuvers).
  epochs: 8
  batch_size: 64
  learning_rate: 0.001
  patience: 3
  reconstruction_weight: 1.0
  seed: 0
  bf16: true
  threads: 2
cdagger:
  # 3 iterations of 3 epochs on at most 8,000 windows each (about 45 s of training per iteration; the gain
  # search flies 6 x 56 aircraft), for C-DAgger and DAgger alike.
  iterations: 3
  epsilon_pqr_rps: 0.001
  gain_candidates:
  - 0.1
  - 0.2
  - 0.35
  - 0.5
  - 0.75
  - 1.0
  rate_floor_rps: 0.05
  epochs_per_iteration: 3
  max_train_windows: 8000
  learning_rate: 0.0005
  dagger_beta: 0.5
  seed: 0
  held_out:
  - - 625.0
    - 10700.0
  - - 725.0
    - 13500.0
  - - 775.0
    - 16500.0
  - - 875.0
    - 19300.0
  - - 675.0
    - 18000.0
  - - 825.0
    - 12000.0
  stable:
    alpha_min_deg: -15.0
    alpha_max_deg: 30.0
    nz_min_g: -4.0
    nz_max_g: 9.0
    max_p_rps: 4.0
    max_q_rps: 2.0
    max_r_rps: 1.0
    min_h_ft: 1000.0
    min_vt_fps: 250.0
tl:
  source_stage: cdagger
  learning_rate: 5.0e-05
  batch_size: 64
  epochs: 2000
  patience: 200
  validation_fraction: 0.15
  scratch_learning_rate: 0.002
  # From scratch the whole 1.1 M-parameter model trains (about 1 s per epoch of the one demo): 60 epochs.
  scratch_epochs: 60
  scratch_patience: 15
  weight_sweep:
  - 0.0
  - 0.1
  - 0.2
  - 0.3
  - 0.4
  seed: 0
adapt:
  aircraft: updated_target
  env:
    c_rl: 0.1
    pqr_deviation_limit_rps: 1.0
    period_s: 0.05
  # The paper trains 1-2 hours per maneuver; 20,000 steps (about 5 min per run with this base policy in the
  # loop, the maneuvers side by side) keep the stage near 15 min. Critic-only updates first, as in the quick
  # profile (without them the residual left zero and never beat TL, measured there).
  timesteps: 20000
  warmup_steps: 1000
  critic_only_updates: 8000
  eval_every: 4000
  learning_rate: 0.0001
  gamma: 0.99
  batch_size: 128
  tau: 0.05
  policy_delay: 8
  target_update_interval: 4
  noise_std: 0.1
  noise_decay: 1.0e-05
  noise_theta: 0.15
  net_arch:
  - 256
  - 256
  buffer_size: 200000
  scratch_c_rl: 1.0
  weight_sweep:
  - 0.0
  - 0.1
  - 0.2
  - 0.3
  - 0.4
  seed: 0
  threads: 2
