# The stage graph. Each stage is a thin script in stages/ over the library in pipeline/;
# every tunable number lives in params.yaml. `dvc repro` runs what changed.
stages:
  simulate:
    cmd: python -m stages.simulate
    deps:
      - pipeline/sim
      - stages/simulate.py
    params:
      - seed
      - simulate
    outs:
      - ${simulate.out_dir}

  ingest:
    cmd: python -m stages.ingest
    deps:
      - ${ingest.log_dir}
      - ${ingest.channel_map}
      - pipeline/ingest.py
      - pipeline/io
      - pipeline/schema.py
      - stages/ingest.py
      - pipeline/clean.py
    params:
      - ingest
      - clean
    outs:
      - data/canonical
      - reports/ingest.json:
          cache: false

  clean:
    cmd: python -m stages.clean
    deps:
      - data/canonical
      - pipeline/clean.py
      - pipeline/dataset.py
      - stages/clean.py
    params:
      - clean
    outs:
      - data/clean
      - reports/clean.json:
          cache: false
      - reports/plots/dataset_beta_ay.png:
          cache: false
    metrics:
      - reports/dataset.json:
          cache: false

  filter:
    cmd: python -m stages.filter
    deps:
      - data/clean
      - pipeline/signal.py
      - stages/filter.py
    params:
      - filter
    outs:
      - data/filtered
      - reports/filter.json:
          cache: false

  split:
    cmd: python -m stages.split
    deps:
      - data/clean
      - pipeline/split.py
      - stages/split.py
    params:
      - seed
      - split
    outs:
      - data/split.json:
          cache: false
