stages:
  trim:
    cmd: pilot trim-grid --params params.yaml --out data/trim/source.parquet --metrics metrics/trim.json
    deps:
      - pilotcore/__init__.py
      - pilotcore/aircraft/__init__.py
      - pilotcore/aircraft/f16.py
      - pilotcore/aircraft/params.py
      - pilotcore/aircraft/state.py
      - pilotcore/aircraft/tables.py
      - pilotcore/aircraft/trim.py
      - pilotcore/data/__init__.py
      - pilotcore/data/io.py
      - pilotcore/errors.py
      - pilotcore/kernels.py
      - pilotcore/settings.py
      - pilotcore/stages/__init__.py
      - pilotcore/stages/project.py
      - pilotcore/stages/trim.py
      - pilotcore/units.py
    params:
      - aircraft.source
      - sweep.grid
    outs:
      - data/trim/source.parquet
    metrics:
      - metrics/trim.json:
          cache: false

  references:
    cmd: pilot references --params params.yaml --demos ${demos.folder} --out data/references
    deps:
      - ${demos.folder}
      - pilotcore/__init__.py
      - pilotcore/data/__init__.py
      - pilotcore/data/compatibility.py
      - pilotcore/data/demos.py
      - pilotcore/data/io.py
      - pilotcore/data/schema.py
      - pilotcore/errors.py
      - pilotcore/kernels.py
      - pilotcore/maneuvers/__init__.py
      - pilotcore/maneuvers/reference.py
      - pilotcore/units.py
    params:
      - references
      - demos.sample_dt_s
      - demos.min_samples
      - demos.compatibility
      - demos.sample_dt_s
      - demos.min_samples
    outs:
      - data/references

  demo_figures:
    cmd: pilot demos plot ${demos.folder} --params params.yaml --out reports/demos
    deps:
      - ${demos.folder}
      - pilotcore/__init__.py
      - pilotcore/data/__init__.py
      - pilotcore/data/compatibility.py
      - pilotcore/data/demos.py
      - pilotcore/data/io.py
      - pilotcore/data/schema.py
      - pilotcore/errors.py
      - pilotcore/evaluate/__init__.py
      - pilotcore/evaluate/figures.py
      - pilotcore/kernels.py
      - pilotcore/units.py
    params:
      - demos.sample_dt_s
      - demos.min_samples
      - demos.compatibility
    outs:
      - reports/demos:
          cache: false

  fmu:
    cmd: pilot fmu build --params params.yaml --source infra/fmu/f16 --out build/fmu/f16.fmu --metrics
      metrics/fmu.json --report reports/fmu.md
    deps:
      - infra/fmu/f16
      - pilotcore/__init__.py
      - pilotcore/aircraft/__init__.py
      - pilotcore/aircraft/change.py
      - pilotcore/aircraft/envelope.py
      - pilotcore/aircraft/f16.py
      - pilotcore/aircraft/fmu_backend.py
      - pilotcore/aircraft/fmu_build.py
      - pilotcore/aircraft/jsbsim_backend.py
      - pilotcore/aircraft/params.py
      - pilotcore/aircraft/source.py
      - pilotcore/aircraft/state.py
      - pilotcore/aircraft/tables.py
      - pilotcore/aircraft/trim.py
      - pilotcore/data/__init__.py
      - pilotcore/data/io.py
      - pilotcore/data/schema.py
      - pilotcore/errors.py
      - pilotcore/evaluate/__init__.py
      - pilotcore/evaluate/equivalence.py
      - pilotcore/kernels.py
      - pilotcore/settings.py
      - pilotcore/stages/__init__.py
      - pilotcore/stages/fmu.py
      - pilotcore/stages/project.py
      - pilotcore/units.py
    params:
      - aircraft.source
    outs:
      - build/fmu/f16.fmu
      - build/fmu/f16.mapping.yaml
      - reports/fmu.md:
          cache: false
    metrics:
      - metrics/fmu.json:
          cache: false

  sweep:
    cmd: pilot sweep --params params.yaml --references data/references --out data/sweep --metrics metrics/sweep.json
      --report reports/sweep.md --recording recordings/sweep.rrd
    deps:
      - data/references
      - flows/__init__.py
      - flows/sweep.py
      - pilotcore/__init__.py
      - pilotcore/aircraft/__init__.py
      - pilotcore/aircraft/airframes.py
      - pilotcore/aircraft/envelope.py
      - pilotcore/aircraft/f16.py
      - pilotcore/aircraft/interface.py
      - pilotcore/aircraft/params.py
      - pilotcore/aircraft/source.py
      - pilotcore/aircraft/state.py
      - pilotcore/aircraft/tables.py
      - pilotcore/aircraft/trim.py
      - pilotcore/closure.py
      - pilotcore/control/__init__.py
      - pilotcore/control/ndi.py
      - pilotcore/data/__init__.py
      - pilotcore/data/compatibility.py
      - pilotcore/data/demos.py
      - pilotcore/data/io.py
      - pilotcore/data/schema.py
      - pilotcore/errors.py
      - pilotcore/evaluate/__init__.py
      - pilotcore/evaluate/rollout.py
      - pilotcore/hold.py
      - pilotcore/kernels.py
      - pilotcore/learn/__init__.py
      - pilotcore/learn/checkpoint.py
      - pilotcore/maneuvers/__init__.py
      - pilotcore/maneuvers/reference.py
      - pilotcore/record/__init__.py
      - pilotcore/record/canonical.py
      - pilotcore/settings.py
      - pilotcore/stages/__init__.py
      - pilotcore/stages/project.py
      - pilotcore/stages/sweep.py
      - pilotcore/units.py
    params:
      - aircraft.source
      - airframes
      - sim.dt_s
      - sweep
      - ndi
      - evaluate
    outs:
      - data/sweep
      - recordings/sweep.rrd
      - reports/sweep.md:
          cache: false
    metrics:
      - metrics/sweep.json:
          cache: false

  bc:
    cmd: pilot bc --params params.yaml --lake data/sweep --references data/references --models models/bc
      --metrics metrics/bc.json --recording recordings/bc.rrd --reports reports/bc
    deps:
      - data/sweep
      - data/references
      - flows/__init__.py
      - flows/bc.py
      - pilotcore/__init__.py
      - pilotcore/aircraft/__init__.py
      - pilotcore/aircraft/envelope.py
      - pilotcore/aircraft/f16.py
      - pilotcore/aircraft/factory.py
      - pilotcore/aircraft/fmu_backend.py
      - pilotcore/aircraft/interface.py
      - pilotcore/aircraft/jsbsim_backend.py
      - pilotcore/aircraft/params.py
      - pilotcore/aircraft/source.py
      - pilotcore/aircraft/state.py
      - pilotcore/aircraft/tables.py
      - pilotcore/aircraft/trim.py
      - pilotcore/control/__init__.py
      - pilotcore/control/ndi.py
      - pilotcore/data/__init__.py
      - pilotcore/data/compatibility.py
      - pilotcore/data/demos.py
      - pilotcore/data/io.py
      - pilotcore/data/schema.py
      - pilotcore/errors.py
      - pilotcore/evaluate/__init__.py
      - pilotcore/evaluate/coverage.py
      - pilotcore/evaluate/figures.py
      - pilotcore/evaluate/perturb.py
      - pilotcore/evaluate/rollout.py
      - pilotcore/hold.py
      - pilotcore/kernels.py
      - pilotcore/learn/__init__.py
      - pilotcore/learn/bc.py
      - pilotcore/learn/checkpoint.py
      - pilotcore/learn/cores.py
      - pilotcore/learn/policy.py
      - pilotcore/maneuvers/__init__.py
      - pilotcore/maneuvers/reference.py
      - pilotcore/record/__init__.py
      - pilotcore/record/canonical.py
      - pilotcore/settings.py
      - pilotcore/stages/__init__.py
      - pilotcore/stages/bc.py
      - pilotcore/stages/project.py
      - pilotcore/units.py
    params:
      - bc
      - evaluate
      - ndi
      - sweep.maneuvers
      - sweep.grid
      - sweep.demo_vt_fps
      - sweep.demo_h_ft
    outs:
      - models/bc
      - recordings/bc.rrd
      - reports/bc:
          cache: false
    metrics:
      - metrics/bc.json:
          cache: false

  cdagger:
    cmd: pilot cdagger --params params.yaml --bc-models models/bc --lake data/sweep --references data/references
      --data data/cdagger --models models/cdagger --metrics metrics/cdagger.json --recordings recordings/cdagger
      --reports reports/cdagger
    deps:
      - models/bc
      - data/sweep
      - data/references
      - flows/__init__.py
      - flows/cdagger.py
      - pilotcore/__init__.py
      - pilotcore/aircraft/__init__.py
      - pilotcore/aircraft/airframes.py
      - pilotcore/aircraft/envelope.py
      - pilotcore/aircraft/f16.py
      - pilotcore/aircraft/factory.py
      - pilotcore/aircraft/fmu_backend.py
      - pilotcore/aircraft/interface.py
      - pilotcore/aircraft/jsbsim_backend.py
      - pilotcore/aircraft/params.py
      - pilotcore/aircraft/source.py
      - pilotcore/aircraft/state.py
      - pilotcore/aircraft/tables.py
      - pilotcore/aircraft/trim.py
      - pilotcore/closure.py
      - pilotcore/control/__init__.py
      - pilotcore/control/ndi.py
      - pilotcore/data/__init__.py
      - pilotcore/data/compatibility.py
      - pilotcore/data/demos.py
      - pilotcore/data/io.py
      - pilotcore/data/schema.py
      - pilotcore/errors.py
      - pilotcore/evaluate/__init__.py
      - pilotcore/evaluate/coverage.py
      - pilotcore/evaluate/figures.py
      - pilotcore/evaluate/paper.py
      - pilotcore/evaluate/perturb.py
      - pilotcore/evaluate/rollout.py
      - pilotcore/hold.py
      - pilotcore/kernels.py
      - pilotcore/learn/__init__.py
      - pilotcore/learn/bc.py
      - pilotcore/learn/cdagger.py
      - pilotcore/learn/checkpoint.py
      - pilotcore/learn/cores.py
      - pilotcore/learn/policy.py
      - pilotcore/maneuvers/__init__.py
      - pilotcore/maneuvers/reference.py
      - pilotcore/record/__init__.py
      - pilotcore/record/canonical.py
      - pilotcore/settings.py
      - pilotcore/stages/__init__.py
      - pilotcore/stages/cdagger.py
      - pilotcore/stages/project.py
      - pilotcore/units.py
    params:
      - airframes
      - cdagger
      - bc
      - ndi
      - evaluate
      - sweep.maneuvers
      - sweep.grid
    outs:
      # persist: an interrupted run keeps its finished iterations and resumes at the next one.
      - data/cdagger:
          persist: true
      - models/cdagger:
          persist: true
      - recordings/cdagger:
          persist: true
      - reports/cdagger:
          cache: false
    metrics:
      - metrics/cdagger.json:
          cache: false

  dagger:
    cmd: pilot cdagger --params params.yaml --bc-models models/bc --lake data/sweep --references data/references
      --data data/dagger --models models/dagger --metrics metrics/dagger.json --method dagger --recordings recordings/dagger
      --reports reports/dagger
    deps:
      - models/bc
      - data/sweep
      - data/references
      - flows/__init__.py
      - flows/cdagger.py
      - pilotcore/__init__.py
      - pilotcore/aircraft/__init__.py
      - pilotcore/aircraft/airframes.py
      - pilotcore/aircraft/envelope.py
      - pilotcore/aircraft/f16.py
      - pilotcore/aircraft/factory.py
      - pilotcore/aircraft/fmu_backend.py
      - pilotcore/aircraft/interface.py
      - pilotcore/aircraft/jsbsim_backend.py
      - pilotcore/aircraft/params.py
      - pilotcore/aircraft/source.py
      - pilotcore/aircraft/state.py
      - pilotcore/aircraft/tables.py
      - pilotcore/aircraft/trim.py
      - pilotcore/closure.py
      - pilotcore/control/__init__.py
      - pilotcore/control/ndi.py
      - pilotcore/data/__init__.py
      - pilotcore/data/compatibility.py
      - pilotcore/data/demos.py
      - pilotcore/data/io.py
      - pilotcore/data/schema.py
      - pilotcore/errors.py
      - pilotcore/evaluate/__init__.py
      - pilotcore/evaluate/coverage.py
      - pilotcore/evaluate/figures.py
      - pilotcore/evaluate/paper.py
      - pilotcore/evaluate/perturb.py
      - pilotcore/evaluate/rollout.py
      - pilotcore/hold.py
      - pilotcore/kernels.py
      - pilotcore/learn/__init__.py
      - pilotcore/learn/bc.py
      - pilotcore/learn/cdagger.py
      - pilotcore/learn/checkpoint.py
      - pilotcore/learn/cores.py
      - pilotcore/learn/policy.py
      - pilotcore/maneuvers/__init__.py
      - pilotcore/maneuvers/reference.py
      - pilotcore/record/__init__.py
      - pilotcore/record/canonical.py
      - pilotcore/settings.py
      - pilotcore/stages/__init__.py
      - pilotcore/stages/cdagger.py
      - pilotcore/stages/project.py
      - pilotcore/units.py
    params:
      - airframes
      - cdagger
      - bc
      - ndi
      - evaluate
      - sweep.maneuvers
      - sweep.grid
    outs:
      # persist: an interrupted run keeps its finished iterations and resumes at the next one.
      - data/dagger:
          persist: true
      - models/dagger:
          persist: true
      - recordings/dagger:
          persist: true
      - reports/dagger:
          cache: false
    metrics:
      - metrics/dagger.json:
          cache: false

  tl:
    cmd: pilot tl --params params.yaml --demos ${demos.folder} --references data/references --models models
      --metrics metrics/tl.json --recording recordings/tl.rrd --reports reports/tl
    deps:
      # The source policy is models/<tl.source_stage> (cdagger by default; bc also listed so either works).
      - models/cdagger
      - models/bc
      - ${demos.folder}
      - data/references
      # The FMU target (params-fmu.yaml) flies it; any other target leaves it unused.
      - build/fmu/f16.fmu
      - build/fmu/f16.mapping.yaml
      - flows/__init__.py
      - flows/tl.py
      - pilotcore/__init__.py
      - pilotcore/aircraft/__init__.py
      - pilotcore/aircraft/envelope.py
      - pilotcore/aircraft/f16.py
      - pilotcore/aircraft/factory.py
      - pilotcore/aircraft/fmu_backend.py
      - pilotcore/aircraft/interface.py
      - pilotcore/aircraft/jsbsim_backend.py
      - pilotcore/aircraft/params.py
      - pilotcore/aircraft/source.py
      - pilotcore/aircraft/state.py
      - pilotcore/aircraft/tables.py
      - pilotcore/aircraft/trim.py
      - pilotcore/control/__init__.py
      - pilotcore/control/ndi.py
      - pilotcore/data/__init__.py
      - pilotcore/data/compatibility.py
      - pilotcore/data/demos.py
      - pilotcore/data/io.py
      - pilotcore/data/schema.py
      - pilotcore/errors.py
      - pilotcore/evaluate/__init__.py
      - pilotcore/evaluate/coverage.py
      - pilotcore/evaluate/figures.py
      - pilotcore/evaluate/paper.py
      - pilotcore/evaluate/perturb.py
      - pilotcore/evaluate/rollout.py
      - pilotcore/hold.py
      - pilotcore/kernels.py
      - pilotcore/learn/__init__.py
      - pilotcore/learn/bc.py
      - pilotcore/learn/checkpoint.py
      - pilotcore/learn/cores.py
      - pilotcore/learn/policy.py
      - pilotcore/learn/transfer.py
      - pilotcore/maneuvers/__init__.py
      - pilotcore/maneuvers/reference.py
      - pilotcore/record/__init__.py
      - pilotcore/record/canonical.py
      - pilotcore/settings.py
      - pilotcore/stages/__init__.py
      - pilotcore/stages/project.py
      - pilotcore/stages/tl.py
      - pilotcore/units.py
    params:
      - tl
      - bc
      - evaluate
      - demos.sample_dt_s
      - demos.min_samples
      - demos.compatibility
      - sweep.maneuvers
      - sweep.demo_vt_fps
      - sweep.demo_h_ft
      - aircraft.target
    outs:
      - models/tl
      - models/tl_scratch
      - recordings/tl.rrd
      - reports/tl:
          cache: false
    metrics:
      - metrics/tl.json:
          cache: false

  adapt:
    cmd: pilot adapt --params params.yaml --tl-models models/tl --references data/references --models models
      --metrics metrics/adapt.json --recording recordings/adapt.rrd --reports reports/adapt --plots plots/adapt
    deps:
      - models/tl
      - data/references
      - build/fmu/f16.fmu
      - build/fmu/f16.mapping.yaml
      - flows/__init__.py
      - flows/adapt.py
      - pilotcore/__init__.py
      - pilotcore/aircraft/__init__.py
      - pilotcore/aircraft/change.py
      - pilotcore/aircraft/envelope.py
      - pilotcore/aircraft/f16.py
      - pilotcore/aircraft/factory.py
      - pilotcore/aircraft/fmu_backend.py
      - pilotcore/aircraft/interface.py
      - pilotcore/aircraft/jsbsim_backend.py
      - pilotcore/aircraft/params.py
      - pilotcore/aircraft/source.py
      - pilotcore/aircraft/state.py
      - pilotcore/aircraft/tables.py
      - pilotcore/aircraft/trim.py
      - pilotcore/closure.py
      - pilotcore/control/__init__.py
      - pilotcore/control/ndi.py
      - pilotcore/data/__init__.py
      - pilotcore/data/compatibility.py
      - pilotcore/data/demos.py
      - pilotcore/data/io.py
      - pilotcore/data/schema.py
      - pilotcore/errors.py
      - pilotcore/evaluate/__init__.py
      - pilotcore/evaluate/figures.py
      - pilotcore/evaluate/rollout.py
      - pilotcore/hold.py
      - pilotcore/kernels.py
      - pilotcore/learn/__init__.py
      - pilotcore/learn/attitude.py
      - pilotcore/learn/bc.py
      - pilotcore/learn/checkpoint.py
      - pilotcore/learn/cores.py
      - pilotcore/learn/env.py
      - pilotcore/learn/policy.py
      - pilotcore/learn/residual.py
      - pilotcore/learn/starts.py
      - pilotcore/learn/transfer.py
      - pilotcore/learn/vecenv.py
      - pilotcore/maneuvers/__init__.py
      - pilotcore/maneuvers/reference.py
      - pilotcore/record/__init__.py
      - pilotcore/record/canonical.py
      - pilotcore/settings.py
      - pilotcore/stages/__init__.py
      - pilotcore/stages/adapt.py
      - pilotcore/stages/project.py
      - pilotcore/units.py
    params:
      - adapt
      - evaluate
      - ndi
      - aircraft
      - sweep.maneuvers
      - sweep.demo_vt_fps
      - sweep.demo_h_ft
    outs:
      - models/adapt
      - models/adapt_scratch
      - recordings/adapt.rrd
      - recordings/adapt_training.rrd
      - reports/adapt:
          cache: false
      - plots/adapt:
          cache: false
    metrics:
      - metrics/adapt.json:
          cache: false

  report:
    # The paper-style tables of every stage, from the metrics (`pilot report --page docs/results.md` also fills
    # the results block of that page).
    cmd: pilot report --metrics metrics --out reports/results.md
    deps:
      - metrics/cdagger.json
      - metrics/dagger.json
      - metrics/tl.json
      - metrics/adapt.json
      - pilotcore/__init__.py
      - pilotcore/data/__init__.py
      - pilotcore/data/io.py
      - pilotcore/errors.py
      - pilotcore/evaluate/__init__.py
      - pilotcore/evaluate/paper.py
      - pilotcore/kernels.py
      - pilotcore/stages/__init__.py
      - pilotcore/stages/report.py
    outs:
      - reports/results.md:
          cache: false

plots:
  # Residual TD3's learning curves per maneuver (`dvc plots show`): the return of every training episode and,
  # at every evaluation, the PQR-MSE and completion of TL + the residual on the updated target.
  - adapt-episode-reward:
      x: timesteps
      y:
        plots/adapt/split_s.json: episode_reward
        plots/adapt/chandelle.json: episode_reward
  - adapt-evaluation-pqr-mse:
      x: timesteps
      y:
        plots/adapt/split_s_evaluations.json: pqr_mse
        plots/adapt/chandelle_evaluations.json: pqr_mse
  - adapt-evaluation-completed:
      x: timesteps
      y:
        plots/adapt/split_s_evaluations.json: completed
        plots/adapt/chandelle_evaluations.json: completed
