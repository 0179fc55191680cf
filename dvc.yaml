# The stage graph (docs/architecture.md, "The DAG"): thin scripts in stages/ over pipeline/, run
# through ops/python (the project's interpreter whatever shell started dvc). Deps: the stage's
# data, the foundations every stage imports, then every other module it imports (checked by
# tests/test_dvc_deps.py), so an edit reruns exactly the stages that run it. Params: the keys a
# stage reads, so editing another budget or section reruns nothing.
stages:
  # one stage per simulated campaign in data.simulate; with your own logs the list is empty
  # and the simulator is not part of the DAG
  simulate:
    foreach: ${data.simulate}
    do:
      cmd: ops/python -m stages.simulate ${item} --out data/raw/${item}
      deps: [pipeline/__init__.py, pipeline/reproducibility.py, pipeline/schema.py,
             pipeline/settings.py, pipeline/tracking, stages/__init__.py, stages/common.py,
             pipeline/dataset.py, pipeline/estimators/catalogue.py, pipeline/sim,
             stages/simulate.py]
      params: [seed, simulate]
      outs: ["data/raw/${item}"]

  ingest:
    cmd: ops/python -m stages.ingest --out data/canonical --report reports/ingest.json
    deps: ["${data.log_dir}", "${data.channel_map}",
           pipeline/__init__.py, pipeline/reproducibility.py, pipeline/schema.py,
           pipeline/settings.py, pipeline/tracking, stages/__init__.py, stages/common.py,
           pipeline/clean.py, pipeline/estimators/catalogue.py, pipeline/ingest.py, pipeline/io,
           stages/ingest.py]
    params: [data.log_dir, data.channel_map, data.catalogue, ingest, clean]
    outs: [data/canonical, {reports/ingest.json: {cache: false}}]

  clean:
    cmd: >-
      ops/python -m stages.clean --canonical data/canonical --out data/clean
      --report reports/clean.json --dataset reports/dataset.json
      --plot reports/plots/dataset_beta_ay.png
    deps: [data/canonical,
           pipeline/__init__.py, pipeline/reproducibility.py, pipeline/schema.py,
           pipeline/settings.py, pipeline/tracking, stages/__init__.py, stages/common.py,
           pipeline/clean.py, pipeline/compensation.py, pipeline/dataset.py,
           pipeline/estimators/catalogue.py, pipeline/io/canonical.py, stages/clean.py]
    params: [clean, compensate]
    outs: [data/clean, {reports/clean.json: {cache: false}},
           {reports/plots/dataset_beta_ay.png: {cache: false}}]
    metrics: [{reports/dataset.json: {cache: false}}]

  filter:
    cmd: ops/python -m stages.filter --clean data/clean --out data/filtered --report reports/filter.json
    deps: [data/clean,
           pipeline/__init__.py, pipeline/reproducibility.py, pipeline/schema.py,
           pipeline/settings.py, pipeline/tracking, stages/__init__.py, stages/common.py,
           pipeline/estimators/catalogue.py, pipeline/io/canonical.py, pipeline/signal.py,
           stages/filter.py]
    params: [filter]
    outs: [data/filtered, {reports/filter.json: {cache: false}}]

  split:
    cmd: ops/python -m stages.split --clean data/clean --out data/split.json
    deps: [data/clean,
           pipeline/__init__.py, pipeline/reproducibility.py, pipeline/schema.py,
           pipeline/settings.py, pipeline/tracking, stages/__init__.py, stages/common.py,
           pipeline/clean.py, pipeline/estimators/catalogue.py, pipeline/io/canonical.py,
           pipeline/split.py, stages/split.py]
    params: [seed, split]
    # cached, as every model: a fresh clone pulls it (no run cache with an uncached output)
    outs: [data/split.json]

  identify:
    cmd: ops/python -m stages.identify --data data/clean --split data/split.json --out models/vehicle.json
    deps: [data/clean, data/split.json,
           pipeline/__init__.py, pipeline/reproducibility.py, pipeline/schema.py,
           pipeline/settings.py, pipeline/tracking, stages/__init__.py, stages/common.py,
           pipeline/estimators/catalogue.py, pipeline/identify.py, pipeline/io/canonical.py,
           pipeline/signal.py, pipeline/vehicle.py, stages/identify.py]
    params: [vehicle, identify]
    outs: [models/vehicle.json]

  tune:
    matrix:
      estimator: [ekf, ekf_tyre, ukf, ukf_tyre]
    cmd: >-
      ops/python -m stages.tune ${item.estimator} --data data/clean --split data/split.json
      --vehicle models/vehicle.json --model models/filters/${item.estimator}.json
      --report reports/tuning/${item.estimator}.json --study studies/tune/${item.estimator}.log
    deps: [data/clean, data/split.json, models/vehicle.json,
           pipeline/__init__.py, pipeline/reproducibility.py, pipeline/schema.py,
           pipeline/settings.py, pipeline/tracking, stages/__init__.py, stages/common.py,
           pipeline/estimators/_kernels, pipeline/estimators/calibration.py,
           pipeline/estimators/catalogue.py, pipeline/estimators/filter_batch.py,
           pipeline/estimators/filter_config.py, pipeline/estimators/filters.py,
           pipeline/io/canonical.py, pipeline/metrics.py, pipeline/signal.py, pipeline/tuning,
           pipeline/vehicle.py, stages/tune.py]
    # evaluate.ay_nl: the non-linear range of the cost, the one evaluate scores
    params: [threads, seed, tune, evaluate.ay_nl]
    # model and study cached, so a fresh clone pulls them (a persisted out has no run cache);
    # the persisted study: a rerun after kill -9 resumes it instead of starting over
    outs: ["models/filters/${item.estimator}.json",
           {"reports/tuning/${item.estimator}.json": {cache: false}},
           {"studies/tune/${item.estimator}.log": {persist: true}}]

  search:
    matrix:
      estimator: [ffnn, ffnn_tyre, rnn, rnn_tyre]
    cmd: >-
      ops/python -m stages.search ${item.estimator} --data data/filtered --split data/split.json
      --model models/networks/${item.estimator} --report reports/search/${item.estimator}.json
      --study studies/search/${item.estimator}
    deps: [data/filtered, data/split.json,
           pipeline/__init__.py, pipeline/reproducibility.py, pipeline/schema.py,
           pipeline/settings.py, pipeline/tracking, stages/__init__.py, stages/common.py,
           pipeline/estimators/calibration.py, pipeline/estimators/catalogue.py,
           pipeline/estimators/networks, pipeline/estimators/sample_sets.py,
           pipeline/estimators/training.py, pipeline/estimators/uncertainty.py,
           pipeline/io/canonical.py, pipeline/metrics.py, pipeline/signal.py, pipeline/tuning,
           stages/search.py]
    # the budget in use only: editing another one reruns nothing; evaluate.ay_nl: the range of
    # the validation KPIs the hybrids choose a network by
    params: [threads, seed, filter, search.storage, search.artifacts, search.sampler,
             search.device, search.budget, "search.budgets.${search.budget}", search.space,
             search.uncertainty, search.heartbeat_interval_s, search.grace_period_s,
             evaluate.ay_nl]
    # persisted for resumption, cached so that a fresh clone pulls it (see tune)
    outs: ["models/networks/${item.estimator}",
           {"reports/search/${item.estimator}.json": {cache: false}},
           {"studies/search/${item.estimator}": {persist: true}}]

  hybrid:
    matrix:
      estimator: [hybrid, hybrid_tyre]
    cmd: >-
      ops/python -m stages.hybrid ${item.estimator} --clean data/clean --filtered data/filtered
      --split data/split.json --filters models/filters --networks models/networks
      --model models/hybrids/${item.estimator} --report reports/hybrid/${item.estimator}.json
      --study studies/hybrid/${item.estimator}
    deps: [data/clean, data/filtered, data/split.json, models/filters, models/networks,
           pipeline/__init__.py, pipeline/reproducibility.py, pipeline/schema.py,
           pipeline/settings.py, pipeline/tracking, stages/__init__.py, stages/common.py,
           pipeline/estimators, pipeline/io/canonical.py, pipeline/metrics.py,
           pipeline/scoring.py, pipeline/signal.py, pipeline/tuning, pipeline/vehicle.py,
           stages/hybrid.py]
    params: [threads, seed, filter, search.storage, search.artifacts, search.sampler,
             search.device, search.budget, "search.budgets.${search.budget}", search.space,
             search.uncertainty, search.heartbeat_interval_s, search.grace_period_s,
             evaluate.ay_nl, hybrid]
    outs: ["models/hybrids/${item.estimator}",
           {"reports/hybrid/${item.estimator}.json": {cache: false}},
           {"studies/hybrid/${item.estimator}": {persist: true}}]

  # the deployable protocol (pipeline/tuning/causal.py): each network's champion configuration
  # retrained on causally low-passed inputs, then each hybrid's chosen candidate on those
  causal_network:
    matrix:
      estimator: [ffnn, ffnn_tyre, rnn, rnn_tyre]
    cmd: >-
      ops/python -m stages.causal ${item.estimator} --clean data/clean --split data/split.json
      --models models --search-report reports/search/${item.estimator}.json
      --model models/causal/networks/${item.estimator}
      --report reports/causal/${item.estimator}.json
    deps: [data/clean, data/split.json, "models/networks/${item.estimator}",
           "reports/search/${item.estimator}.json",
           pipeline/__init__.py, pipeline/reproducibility.py, pipeline/schema.py,
           pipeline/settings.py, pipeline/tracking, stages/__init__.py, stages/common.py,
           pipeline/estimators, pipeline/io/canonical.py, pipeline/metrics.py,
           pipeline/scoring.py, pipeline/signal.py, pipeline/tuning, pipeline/vehicle.py,
           stages/causal.py]
    params: [threads, seed, filter, search.storage, search.artifacts, search.sampler,
             search.device, search.budget, "search.budgets.${search.budget}", search.space,
             search.uncertainty, search.heartbeat_interval_s, search.grace_period_s,
             evaluate.ay_nl, causal]
    outs: ["models/causal/networks/${item.estimator}",
           {"reports/causal/${item.estimator}.json": {cache: false}}]

  causal_hybrid:
    matrix:
      estimator: [hybrid, hybrid_tyre]
    cmd: >-
      ops/python -m stages.causal ${item.estimator} --clean data/clean --split data/split.json
      --models models --hybrid-report reports/hybrid/${item.estimator}.json
      --causal-networks models/causal/networks
      --model models/causal/hybrids/${item.estimator}
      --report reports/causal/${item.estimator}.json
    deps: [data/clean, data/split.json, models/filters, "models/hybrids/${item.estimator}",
           "reports/hybrid/${item.estimator}.json", models/causal/networks/ffnn,
           models/causal/networks/ffnn_tyre, models/causal/networks/rnn,
           models/causal/networks/rnn_tyre,
           pipeline/__init__.py, pipeline/reproducibility.py, pipeline/schema.py,
           pipeline/settings.py, pipeline/tracking, stages/__init__.py, stages/common.py,
           pipeline/estimators, pipeline/io/canonical.py, pipeline/metrics.py,
           pipeline/scoring.py, pipeline/signal.py, pipeline/tuning, pipeline/vehicle.py,
           stages/causal.py]
    params: [threads, seed, filter, search.storage, search.artifacts, search.sampler,
             search.device, search.budget, "search.budgets.${search.budget}", search.space,
             search.uncertainty, search.heartbeat_interval_s, search.grace_period_s,
             evaluate.ay_nl, causal]
    outs: ["models/causal/hybrids/${item.estimator}",
           {"reports/causal/${item.estimator}.json": {cache: false}}]

  evaluate:
    cmd: >-
      ops/python -m stages.evaluate --data data/clean --split data/split.json --models models
      --causal models/causal --reports reports --causal-reports reports/causal_eval
    deps: [data/clean, data/split.json, models/filters, models/networks, models/hybrids,
           models/causal/networks, models/causal/hybrids,
           pipeline/__init__.py, pipeline/reproducibility.py, pipeline/schema.py,
           pipeline/settings.py, pipeline/tracking, stages/__init__.py, stages/common.py,
           pipeline/ablation.py, pipeline/compensation.py, pipeline/consistency.py,
           pipeline/contrasts.py, pipeline/estimators,
           pipeline/evaluate, pipeline/evidence.py, pipeline/io/canonical.py, pipeline/kpi.py,
           pipeline/metrics.py, pipeline/reporting, pipeline/robust.py, pipeline/scoring.py,
           pipeline/scoring_pool.py, pipeline/signal.py, pipeline/startup.py, pipeline/tuning,
           pipeline/vehicle.py, stages/evaluate.py]
    params: [threads, seed, evaluate, filter, data.simulate, data.log_dir, search.budget,
             "search.budgets.${search.budget}", causal.seeds]
    # seeds.json: every seed of the searched networks on test (metrics.json: the shipped ones)
    outs: [{reports/kpi_tables.md: {cache: false}}, {reports/findings.md: {cache: false}},
           {reports/kpi_details.json: {cache: false}}, {reports/power.json: {cache: false}},
           {reports/per_manoeuvre.csv: {cache: false}}, {reports/seeds.json: {cache: false}},
           {reports/plots/evaluate: {cache: false}},
           # the deployable protocol's own reports (pipeline.evaluate.causal)
           {reports/causal_eval/kpi_tables.md: {cache: false}},
           {reports/causal_eval/findings.md: {cache: false}},
           {reports/causal_eval/protocol.json: {cache: false}}]
    metrics: [{reports/metrics.json: {cache: false}}, {reports/uncertainty.json: {cache: false}},
              {reports/metrics_powered.json: {cache: false}},
              {reports/causal_eval/metrics.json: {cache: false}}]

  # evaluate's results into MLflow (stages/log_results.py): runs on every `dvc repro`, since a
  # fresh clone skips or restores every other stage and would otherwise log nothing; keyed on
  # the content of its deps it logs nothing twice, and without outputs it leaves dvc.lock alone
  log_results:
    cmd: ops/python -m stages.log_results --reports reports --models models
    always_changed: true
    deps: [reports/metrics.json, reports/uncertainty.json, reports/kpi_details.json,
           reports/kpi_tables.md, reports/findings.md, reports/per_manoeuvre.csv,
           reports/plots/evaluate, reports/causal_eval/metrics.json, models/filters,
           models/networks, models/hybrids, models/causal,
           pipeline/__init__.py, pipeline/reproducibility.py, pipeline/schema.py,
           pipeline/settings.py, pipeline/tracking, stages/__init__.py, stages/common.py,
           pipeline/clean.py, pipeline/compensation.py, pipeline/estimators, pipeline/io,
           pipeline/metrics.py,
           pipeline/mlflow_model.py, pipeline/mlflow_ui.py, pipeline/predict.py,
           pipeline/results.py, pipeline/signal.py, pipeline/vehicle.py, stages/log_results.py]
    params: [data.log_dir]

# The evaluate stage's series, one colour per estimator: DVC's default template colours by
# revision and tells the columns apart by dash pattern only (7 of them for 10 estimators).
# config/plots/estimators.json fixes each estimator's colour in every plot (the reference beta
# black; one hue per family, the tyre variant darker) and dashes by revision in `dvc plots diff`.
plots:
  - Fig6/8 sideslip error distribution:
      {template: config/plots/estimators.json, x: error_deg, x_label: sideslip error (deg),
       y_label: test samples per bin,
       y: {reports/plots/evaluate/error_hist.csv: [ekf, ekf_tyre, ukf, ukf_tyre, ffnn, ffnn_tyre, rnn, rnn_tyre, hybrid, hybrid_tyre]}}
  - Fig5 model-based, limit j_turn:
      {template: config/plots/estimators.json, x: t, x_label: time (s),
       y_label: sideslip angle beta (deg),
       y: {reports/plots/evaluate/jturn_limit.csv: [beta, ekf, ekf_tyre, ukf, ukf_tyre]}}
  - Fig7 data-driven, limit j_turn:
      {template: config/plots/estimators.json, x: t, x_label: time (s),
       y_label: sideslip angle beta (deg),
       y: {reports/plots/evaluate/jturn_limit.csv: [beta, ffnn, ffnn_tyre, rnn, rnn_tyre]}}
  - Hybrids, limit j_turn:
      {template: config/plots/estimators.json, x: t, x_label: time (s),
       y_label: sideslip angle beta (deg),
       y: {reports/plots/evaluate/jturn_limit.csv: [beta, ukf_tyre, ffnn_tyre, hybrid, hybrid_tyre]}}
  - Calibration of the intervals (observed coverage vs nominal):
      {template: config/plots/estimators.json, x: nominal, x_label: nominal coverage of the interval,
       y_label: observed coverage on the test set,
       y: {reports/plots/evaluate/calibration.csv: [ekf, ekf_tyre, ukf, ukf_tyre, ffnn, ffnn_tyre, rnn, rnn_tyre, hybrid, hybrid_tyre]}}
  - Fig10 slalom:
      {template: config/plots/estimators.json, x: t, x_label: time (s),
       y_label: sideslip angle beta (deg),
       y: {reports/plots/evaluate/slalom.csv: [beta, ekf_tyre, ukf_tyre, ffnn_tyre, rnn_tyre]}}
  - Fig10 track_lap:
      {template: config/plots/estimators.json, x: t, x_label: time (s),
       y_label: sideslip angle beta (deg),
       y: {reports/plots/evaluate/track_lap.csv: [beta, ekf_tyre, ukf_tyre, ffnn_tyre, rnn_tyre]}}
  - Fig4 skidpad front axle force:
      {template: config/plots/series.json, x: t, x_label: time (s),
       y_label: front axle lateral force (N),
       y: {reports/plots/evaluate/skidpad_front_force.csv: [fy_front, fy_front_ekf, fy_front_ekf_tyre]}}
  - reports/plots/evaluate/fig4.png
  - reports/plots/evaluate/fig5.png
  - reports/plots/evaluate/fig6.png
  - reports/plots/evaluate/fig7.png
  - reports/plots/evaluate/fig8.png
  - reports/plots/evaluate/fig9.png
  - reports/plots/evaluate/fig10.png
  - reports/plots/evaluate/fig11_intervals.png
  - reports/plots/evaluate/calibration.png
  - reports/plots/dataset_beta_ay.png
