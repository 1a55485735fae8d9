stages:
  trim:
    cmd: pilot trim-grid --params params.yaml --out data/trim/source.parquet --metrics metrics/trim.json
    deps:
      - pilotcore/aircraft
      - pilotcore/config.py
      - pilotcore/data
    params:
      - aircraft.source
      - sweep.grid
    outs:
      - data/trim/source.parquet
    metrics:
      - metrics/trim.json:
          cache: false

  references:
    cmd: pilot references --params params.yaml --demos datasets/demos --out data/references
    deps:
      - datasets
      - pilotcore/maneuvers/reference.py
      - pilotcore/data/demos.py
    params:
      - references
      - demos.sample_dt_s
      - demos.min_samples
    outs:
      - data/references

  demo_figures:
    cmd: pilot demos plot datasets/demos --params params.yaml --out reports/demos
    deps:
      - datasets
      - pilotcore/evaluate/figures.py
    params:
      - demos.sample_dt_s
      - demos.min_samples
    outs:
      - reports/demos:
          cache: false

  sweep:
    cmd: pilot sweep --params params.yaml --references data/references --out data/sweep --metrics metrics/sweep.json
      --report reports/sweep.md --recording recordings/sweep.rrd
    deps:
      - data/references
      - pilotcore/aircraft
      - pilotcore/control/ndi.py
      - pilotcore/evaluate/rollout.py
      - pilotcore/learn/sweep.py
      - pilotcore/record
      - flows/sweep.py
    params:
      - aircraft.source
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
      - pilotcore/learn/bc.py
      - pilotcore/learn/policy.py
      - pilotcore/evaluate
      - pilotcore/aircraft
      - pilotcore/control
      - flows/bc.py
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
      --data data/cdagger --models models/cdagger --metrics metrics/cdagger.json
    deps:
      - models/bc
      - data/sweep
      - data/references
      - pilotcore/learn/cdagger.py
      - pilotcore/learn/bc.py
      - pilotcore/evaluate
      - pilotcore/aircraft
      - pilotcore/control
      - flows/cdagger.py
    params:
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
    metrics:
      - metrics/cdagger.json:
          cache: false
