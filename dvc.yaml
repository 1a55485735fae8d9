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
