# The paper profile, an overlay on params.yaml: only what differs from the quick profile is set here; every
# other key is params.yaml's. The paper's 7 x 8 trim grid, the paper-sized policy (1.1 M parameters) and
# training budgets sized to run end to end in about 90 minutes on 2 CPU cores (the paper's own budgets would
# take hours here). `make pipeline-paper` runs it as a DVC experiment (`dvc exp run --temp -S ...`, the values
# below given by `pilot profile params-paper.yaml`): params.yaml is never rewritten, and an interrupted run
# leaves the workspace as it was.
sweep:
  grid:
    vt_fps: [600.0, 650.0, 700.0, 750.0, 800.0, 850.0, 900.0]
    h_ft: [10000.0, 11428.6, 12857.1, 14285.7, 15714.3, 17142.9, 18571.4, 20000.0]
  chunks: 8

bc:
  # The paper's composite autoencoder (1,111,317 parameters): encoder 256 x 2, decoder 128, head 256-128.
  architecture:
    encoder_hidden: 256
    encoder_layers: 2
    decoder_hidden: 128
    head_hidden: [256, 128]
  # Training budgets were sized to the 90-minute goal on 2 CPU cores from measured rates (561 windows/s for this
  # model with bfloat16 autocast, native kernels): BC 8 epochs (about 12 min for both maneuvers).
  epochs: 8
  learning_rate: 0.001
  patience: 3
  # float32: bfloat16 autocast has no portable form (oneDNN's bfloat16 LSTM is AVX-512/AMX only and rounds with the
  # CPU's own instructions); true trains in bfloat16 with PILOT_KERNELS=native only (docs/reproducibility.md).
  bf16: false

cdagger:
  # 3 iterations of up to 8 epochs (early stopping on the validation loss, bc.patience) on 10,000 windows drawn
  # afresh from the aggregate each iteration, for C-DAgger and DAgger alike: about 26 min for C-DAgger, the gain
  # search's rollouts (6 x 56 aircraft) most of it (`pilot bench cdagger --profile params-paper.yaml`). Three
  # iterations complete the Chandelle on the whole grid; the Split-S needed 8 (measured), which with this
  # budget would take the profile to about two hours on 2 cores.
  iterations: 3
  epochs_per_iteration: 8
  max_train_windows: 10000

tl:
  # From scratch the whole 1.1 M-parameter model trains (about 1 s per epoch of the one demo): 60 epochs.
  scratch_epochs: 60
  scratch_patience: 15

adapt:
  # The paper trains 1-2 hours per maneuver; 100,000 steps, 8 environments side by side, take about 6 min per
  # run with this base policy in the loop (`pilot bench adapt --paper-size-base`, docs/adaptation.md).
  timesteps: 100000
  # Both maneuvers at that budget (params.yaml's own per-maneuver budgets are the quick profile's).
  maneuver_timesteps:
    split_s: 0
    chandelle: 0
  eval_every: 5000
  critic_only_updates: 2000
  threads: 1
