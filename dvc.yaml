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
