# Every tunable number of the pipeline, one section per stage. Defaults follow the paper
# (Bertipaglia et al., "Model-based vs data-driven estimation of vehicle sideslip angle and
# benefits of tyre force measurements", cited in the README) unless a comment says otherwise.
seed: 20221
# torch's and numba's threads in every stage: counts, never the machine's cores, since another
# count splits reductions differently and changes the last bits (pipeline/reproducibility.py);
# a machine with fewer cores runs the same counts, only slower
threads:
  # one: beside any other process, two torch threads on two cores ran the paper LSTM's epoch
  # in 30.2 s against 2.6 s with one (OpenMP's threads wait on each other; measured on this
  # 2-core machine); the champion's seeds use both cores as processes (search.budgets seed_workers)
  torch: 1
  numba: 2            # the filters' batch kernel, whose results do not depend on it (tested)

vehicle:              # paper section 2.3 (BMW 3 series); another car: docs/filters.md
  mass: 1970.0        # kg
  izz: 3498.0         # kg m^2, yaw inertia; null: approximated as mass lf lr (logged)
  lf: 1.47            # m, CG to front axle
  lr: 1.41            # m, CG to rear axle
  cf: null            # N/rad, front axle cornering stiffness; null: identified
  cr: null            # N/rad, rear axle cornering stiffness; null: identified
  mu: null            # tyre-road friction, both axles; null: identified

data:                 # the campaign the pipeline runs on (README, "Bring your own logs")
  # Simulated campaigns: each name here is written by the `simulate` stage to data/raw/<name>.
  # For your own logs set `simulate: []`: the simulator then is not part of the DAG at all.
  simulate: [proving_ground]
  log_dir: data/raw/proving_ground                     # the folder ingest reads
  channel_map: config/channel_maps/proving_ground.yaml # vendor channel names and units -> canonical
  catalogue: catalogue.csv                             # next to the logs: file, manoeuvre_id, type[, esc]

simulate:             # the built-in synthetic proving ground (pipeline/sim)
  n_manoeuvres: 216
  # type mix: counts whose 10 % test share is the paper's test composition
  type_mix:
    lane_change: 38
    slalom: 38
    random_steer: 19
    j_turn: 46
    spiral: 28
    braking_in_turn: 19
    skidpad: 19
    track_lap: 9
  esc_on_fraction: 0.5
  mu_mean: 1.0
  mu_spread: 0.05                 # mu uniform in mu_mean +- mu_spread
  step_s: 0.0025                  # RK4 step; halving it changes beta by < 1e-6 deg
  n_workers: 2
  # an independent test campaign (same vehicle, sensors and type mix, its own seed) that only
  # evaluate reads: 5x the paper's 23-manoeuvre test composition; 0: none
  powered_test_manoeuvres: 115
  # the sensors' profile (pipeline/sim/realism.py): ideal (datasheet white noise at the CG)
  # or test_track (a real car's vibration, lever arm, drift, CAN latency, ABS speed, dropouts)
  sensors: ideal

ingest:
  sample_rate_hz: 100.0
  despike_fast_channels: true     # despike channels faster than 100 Hz before resampling (clean's thresholds)
  on_error: fail                  # fail, or skip an unreadable log with a counted warning
  workers: 2

clean:
  vx_min: 2.5                     # m/s, paper section 4.1
  hampel_window_s: 0.03           # half-width of the moving median (a glitch is 1-2 samples)
  scale_window_s: 0.25            # half-width over which genuine dynamics count as rough
  hampel_n_sigma: 6.0             # robust sigmas for a sample to be a candidate spike
  agree_n_sigma: 4.0              # robust sigmas in a related channel that confirm real dynamics
  max_spike_s: 0.05               # a longer run of candidates is dynamics, not a spike
  max_gap_s: 0.05                 # removed runs up to this long are interpolated
  min_samples: 50                 # a manoeuvre shorter than this after cleaning is reported and excluded

compensate:           # what clean undoes of a real car's sensors after cleaning (pipeline/compensation.py, docs/realism.md)
  # each is switchable; the clean report gives what each changed, and evaluate scores the tuned
  # filters with each one taken back out (the ablation)
  can_latency: false              # estimate the CAN's (vx, steering) lag behind the IMU over the campaign, undo it
  max_latency_s: 0.2              # the largest lag searched for
  lever_arm: false                # move the IMU's ax and ay to the CG
  imu_position: [0.0, 0.0]        # m, the IMU from the CG: x forward, y left (a tunnel mount: about [-0.45, -0.15])
  yaw_acceleration_hz: 5.0        # causal low-pass of the yaw rate before its derivative (lever arm)
  roll: false                     # take gravity through the body's roll out of ay
  roll_gradient_deg_per_g: 3.5    # the car's body roll per g (a saloon 3-4, a hatchback 4-5, an SUV 5-6)

filter:
  mode: zero_phase                # zero_phase (paper) or causal
  cutoff_hz: 5.0
  numtaps: 51                     # FIR length; causal mode delays by (numtaps-1)/2 samples = 0.25 s
  window: hamming

split:
  train: 0.75
  val: 0.15
  test: 0.10

gate:                 # the regression gate (python -m stages.gate, pipeline/gate.py)
  # paired (the champion's models at hand, --baseline-models): candidate and champion on the
  # same test manoeuvres; a KPI regresses when its paired interval lies wholly above the margin
  # max(absolute, the rerun difference, z sqrt(2) x the seeds' std on the test set)
  absolute: 0.01      # deg, the smallest margin
  confidence: 0.95
  bootstrap_resamples: 2000
  min_manoeuvres: 10  # fewer common test manoeuvres: nothing decided
  # unpaired (two metrics.json files only): a KPI regresses when new > old * (1 + relative) + absolute
  relative: 0.05

identify:             # axle tyre parameters from the training set (pipeline/identify.py)
  method: auto        # forces (least squares on measured axle forces) | imu (steady cornering) | auto
  vx_min: 5.0         # m/s
  ax_max: 3.0         # m/s^2, samples with more longitudinal acceleration are left out
  decimate: 5
  yaw_acc_max: 0.1    # rad/s^2, quasi-steady threshold of the imu method
  lowpass_hz: 5.0
  mu_bounds: [0.2, 2.0]
  c_bounds: [1.0e+4, 1.0e+6]   # N/rad per axle
  ay_gain: true       # identify the accelerometer's roll-gravity gain from the axle forces (forces method)

tune:                 # two-stage Bayesian optimisation of the filters (pipeline/tuning/tune.py, tsbo.py)
  # Sized for the 216-manoeuvre set on 2 cores: the four stages together within 5 minutes (a
  # filter pass over the ~510k training samples takes 0.1-0.3 s, a GP proposal 0.3 s in 2-D
  # and ~1 s in 6-D on a shared 2-core machine).
  storage: null       # null: the stage's journal file (studies/tune/<estimator>.log); or postgresql://...
  backend: optuna     # optuna | skopt (gp_minimize)
  sampler: gp         # gp | tpe | random (optuna backend)
  n_stage1: 20        # evaluations in the global stage (Y1: sigma_vy, sigma_r)
  n_stage2: 20        # evaluations in the focused stage
  n_stage1_tyre: 24   # Y2 adds Tr, the hysteresis lower threshold, r_max and the slope
  n_stage2_tyre: 24
  shrink: 0.25        # the focused box spans this share of each log-scaled range
  n_startup: 8        # random evaluations before the GP takes over in stage 1
  n_startup_stage2: 3 # counting the stage-1 evaluations inside the focused box
  cost_nl_weight: 0.5 # beta term = RMSE + this * non-linear RMSE (deg)
  # beta: the beta term only; beta_innovation: the TSBO paper's "average sum of the states' and
  # measurements' estimation error", the beta term and each measurement's RMS innovation, each
  # divided by its signal's std on the training set (docs/filters.md, "Tuning cost")
  cost: beta
  consistency_weight: 0.0  # penalty on NIS / NEES outside their chi-square bounds (0: none)
  noise_box: null     # null: R from sensor statistics (paper); f: tuned in [s/f, s*f] (departure)
  eq6_band: literal   # Eq. 6 inside the hysteresis band: literal (paper) | clipped, max(dF - Tr, 0)
  calibrate_std: true   # beta_std = sqrt(a^2 std_P^2 + b^2), a and b fitted on validation
  mu_box: 1.1         # null: the identified friction; f: mu tuned in [mu/f, mu*f] (departure)
  top_k_validation: 5 # the best few by training cost are compared on the validation set
  max_samples_per_manoeuvre: null  # decimation: keep only the first n samples of each
  # The log-scaled search box, for the paper's 1970 kg car: the bounds in newtons (tr, r_max,
  # slope) scale with the vehicle's mass, and r_max is capped at 0.95 x the nominal force sigma
  # (pipeline/tuning/objective.py). Measured on the 216-manoeuvre set (docs/filters.md, "What
  # the tuning finds"): the training cost has an interior minimum in sigma_r near 3e-4 rad/s
  # per step and falls monotonically to a plateau as sigma_vy -> 0 (flat below ~1e-5 m/s per
  # step); a lower bound of 1e-4 sat on the slope of that plateau. Upper ends above ~1e-2 only
  # give diverging or 3-5x worse filters.
  box:
    sigma_vy: [1.0e-7, 0.1]     # m/s per 0.01 s step
    sigma_r: [1.0e-6, 0.1]      # rad/s per step
    tr: [50.0, 5000.0]          # N
    tr_low_ratio: [0.05, 1.0]   # tr_low / tr
    r_max: [1.0, 1000.0]        # N
    slope: [20.0, 5000.0]       # N
  # absolute overrides of the box (not mass-scaled); bounds for sigma_ay, sigma_yaw_rate,
  # sigma_fy or mu make them tuned too
  bounds: {}
  noise: {cutoff_hz: 5.0, numtaps: 51}   # observation noise: what lies above this low-pass
  initial: {p0_vy: 0.5, p0_r: 0.05}      # initial covariance
  ukf: {alpha: 1.0, beta: 2.0, kappa: 1.0}
  log_trials: true    # one nested MLflow run per evaluation
  # shared (RDB) storage: a worker silent for grace_period_s is dead and its trial redone
  heartbeat_interval_s: 5
  grace_period_s: 20

search:               # Bayesian hyper-parameter search of the networks (pipeline/tuning/search/)
  storage: null       # null: the stage's journal file (studies/search/<estimator>/); or postgresql://...
  # the trials' networks: null = the study folder's artifacts/; s3://bucket[/prefix] (the
  # endpoint from AWS_ENDPOINT_URL), so that workers on other machines share no file system
  artifacts: null
  sampler: tpe        # tpe | gp
  device: auto        # auto: CUDA when present, else the CPU
  budget: default     # one of the budgets below: default | tiny | paper
  # shared (RDB) storage: a worker silent for grace_period_s is dead and its trial redone
  heartbeat_interval_s: 5
  grace_period_s: 20
  # what a trial may choose, per network kind (pipeline/tuning/search/space.py); each holds the
  # paper's configuration, the first trial. A budget's lstm_modes / antisymmetric narrow it.
  # (the lstm's: the ffnn's where it names no value of its own: YAML's merge key, which DVC
  # and the stages read alike)
  space:
    ffnn: &space
          {max_layers: 3, units: [16, 512], dropout: [0.0, 0.5], lr: [1.0e-4, 3.0e-3],
           batch_sizes: [256, 512, 1024, 2048], antisymmetric: [false, true],
           lstm_modes: [sequence, window], windows: [10, 15, 20, 25, 30, 40],
           chunk_lens: [50, 100, 200, 400], seq_batch_sizes: [1024, 2048, 4096]}
    # LSTM widths up to 128 (the paper's are 100/80 and 100/50): with budgets of trials rather
    # than seconds every trial runs in full, and two of 22 trials over 128 units, 181/.. and
    # 190/67, ran their 9 epochs in 180 and 78 s against the paper trial's 14 s (measured on
    # this 2-core machine beside a test run), a third of the 36-trial search; the last
    # wall-clock searches' champions had 30/93 and 53 units
    lstm: {<<: *space, max_layers: 2, units: [16, 128], batch_sizes: [128, 256, 512, 1024]}
  # MC-dropout passes of the beta_std calibration (docs/networks.md, "Uncertainty"): sized so
  # that evaluate's 23 test manoeuvres with the four networks take <= ~30 s on 2 cores (the
  # ffnn's validation likelihood stopped improving at ~50 passes; an LSTM pass costs ~40x an
  # FFNN one). stride: the MC variance at every 10th sample (10 Hz), interpolated: the inputs
  # are low-passed at 5 Hz, and on the validation set this moved the MC std by 0.3 % (rnn) and
  # 1.5 % (ffnn) at the 95th percentile, against 13-20 % median seed-to-seed noise, for a tenth
  # of the cost. Not part of the study's identity: it acts on the best network after the search.
  uncertainty: {passes_ffnn: 50, passes_lstm: 20, stride: 10, seed: 0}
  # Budgets are counts (issue 22): trials, epochs and samples decide, so the same commit and
  # params give the same networks on any machine, idle or busy. Per network kind: n_trials
  # trials (timeout_s: a wall-clock safety cap, null: none; when it fires the search says so
  # in its report, in MLflow (tag wall_clock_capped) and in findings.md, because that run is
  # no longer reproducible), Hyperband's epochs (min_epochs, x reduction_factor per rung, up
  # to max_epochs), random training windows per epoch (null: all), every val_stride-th
  # validation sample in the per-epoch loss (a sequence LSTM runs every row whatever the
  # stride: the FFNN's stride scores the same samples), early-stopping patience (null: the
  # paper's, 20 FFNN / 4 LSTM), the sampler's random start-up trials; then the best trial's
  # configuration trained to convergence `seeds` times (epochs of final_epoch_samples (null:
  # epoch_samples), the learning rate halved after final_lr_patience + 1 epochs without a
  # better val loss (null: constant), early stopping once it has seen a trial's max_epochs of
  # samples, at most final_max_epochs; final_max_s: a safety cap as timeout_s), one torch
  # thread a seed in seed_workers processes (a count of processes: the seeds' bits do not
  # depend on it), the best on val shipped and every seed scored on test (findings.md).
  # lstm_modes / antisymmetric: what the search may choose (null: window and sequence, with
  # and without the mirror prior; the paper's budget keeps the paper's: [window], [false]);
  # paper_lstm_mode: the mode of the enqueued paper LSTM trial (null: window): sequence in the
  # default budget, since a window trial costs ~16x per target (issue 14); the paper's budget
  # trains it the paper's way.
  # pruner: hyperband | asha (Hyperband's first bracket alone: every trial may stop after
  # min_epochs, where Hyperband's later brackets' first trials would each run max_epochs)
  # Each budget's lstm holds the ffnn's values where it names none of its own (`<<:`).
  budgets:
    # at least the trials the last wall-clock budget ran on a quiet machine (35, 46, 34, 36);
    # FFNN champions of at most 20 epochs of 100k samples: with 12, four of five seeds had
    # their best epoch at 9-11 of 12 (measured), still improving
    default:
      ffnn: &default_budget
            {n_trials: 46, timeout_s: null, max_epochs: 9, min_epochs: 1, reduction_factor: 3,
             epoch_samples: 30000, val_stride: 8, patience: 4, n_startup_trials: 8,
             final_max_epochs: 20, final_max_s: null, final_epoch_samples: 100000,
             final_lr_patience: 1, bootstrap_count: 2, seeds: 5, seed_workers: 2,
             lstm_modes: null, antisymmetric: null,
             paper_lstm_mode: null, pruner: asha}
      # sequence mode only: a window-mode trial's first epoch alone took ~12 s, a sequence
      # one ~0.8 s with its validation (measured, issue 14)
      lstm: {<<: *default_budget, n_trials: 36, patience: 6, final_max_epochs: 40,
             final_epoch_samples: 50000, lstm_modes: [sequence], paper_lstm_mode: sequence}
    # the end-to-end smoke test (profiles/tiny.yaml sets search.budget: tiny)
    tiny:
      ffnn: &tiny_budget
            {n_trials: 2, timeout_s: null, max_epochs: 2, min_epochs: 1, reduction_factor: 3,
             epoch_samples: 5000, val_stride: 10, patience: null, n_startup_trials: 1,
             final_max_epochs: 2, final_max_s: null, final_epoch_samples: null,
             final_lr_patience: null, bootstrap_count: 0, seeds: 2, seed_workers: 2,
             lstm_modes: null, antisymmetric: null,
             paper_lstm_mode: null, pruner: hyperband}
      lstm: {<<: *tiny_budget, n_trials: 1, max_epochs: 1, epoch_samples: 2000, val_stride: 20,
             final_max_epochs: 1, paper_lstm_mode: sequence}
    # the paper's training (every window, every epoch, patience-driven stop) with a real
    # search: hours on a CPU, minutes per trial on a GPU
    paper:
      ffnn: &paper_budget
            {n_trials: 60, timeout_s: null, max_epochs: 400, min_epochs: 20, reduction_factor: 3,
             epoch_samples: null, val_stride: 1, patience: null, n_startup_trials: 10,
             final_max_epochs: 400, final_max_s: null, final_epoch_samples: null,
             final_lr_patience: null, bootstrap_count: 0, seeds: 5, seed_workers: 2,
             lstm_modes: [window], antisymmetric: [false],
             paper_lstm_mode: null, pruner: hyperband}
      lstm: {<<: *paper_budget, n_trials: 40, max_epochs: 100, min_epochs: 5,
             final_max_epochs: 100, paper_lstm_mode: window}

hybrid:               # the hybrid estimators (pipeline/tuning/hybrid.py, pipeline/estimators/hybrids.py)
  # the UKF-informed network is searched with the search section's settings and budget
  storage: null       # its study: null = the stage's journal file (studies/hybrid/<name>/); or postgresql://...
  fusion:             # the network-informed UKF: two-stage BO of its noise on the validation set
    n_stage1: 14
    n_stage2: 10
    n_startup: 6
    n_startup_stage2: 3
    shrink: 0.25
    sampler: gp
    cost_nl_weight: 0.5
    bounds:
      sigma_vy: [1.0e-7, 0.1]          # m/s per step
      sigma_r: [1.0e-6, 0.1]           # rad/s per step
      # pseudo-measurement std = scale * the network's std; 0.1 bound the first tuning
      pseudo_beta_scale: [0.01, 10.0]

causal:               # the deployable protocol (pipeline/tuning/causal.py, stages causal_*)
  # seeds of each champion configuration retrained on causally low-passed inputs, the best
  # on val shipped; null: as many as its search trained (search.budgets.<budget>.seeds), so
  # that both protocols ship the best of the same number of seeds (with one causal seed
  # against the best of three, the LSTMs' seed spread of 0.34-0.60 deg val RMSE would be
  # read as the protocol's cost)
  seeds: null

evaluate:
  estimators: [ekf, ekf_tyre, ukf, ukf_tyre, ffnn, ffnn_tyre, rnn, rnn_tyre, hybrid, hybrid_tyre]
  # m/s^2, the non-linear region (paper section 4.2) of the _nl KPIs: tune's cost, the search's
  # and the hybrids' validation KPIs and the gate read it too, so every level optimises what
  # evaluate reports (dvc.yaml lists evaluate.ay_nl in their params)
  ay_nl: 4.0
  # resamples over test manoeuvres (and the networks' seeds): findings.md's Holm adjustment over
  # ~80 decisions needs p <= 0.05 / 80 = 6e-4, and the smallest bootstrap p is 2 / (B + 1)
  bootstrap_resamples: 10000
  confidence: 0.95
  hist_bin_deg: 0.25          # Fig. 6 and 8
  interval_confidence: 0.95   # the Gaussian interval whose coverage and width are reported
  min_test_manoeuvres: 10     # below this, findings.md decides no claim (the tables still show the values)
  equivalence_pct: 5.0        # an improvement interval within +- this is "equivalent" (findings.md)
  power: 0.8                  # reports/power.json: the smallest difference found with this power
  # processes scoring the estimators and the networks' seeds, each on threads.torch threads
  # (a count of processes, not the machine's cores: no result depends on it, tested)
  workers: 2
  # s, the start-up window: kpi_tables.md sets each estimator's error in the first startup_s of
  # every test series (each begins where the run crossed clean.vx_min, where an invalid stretch
  # ended, or at the log's start: where the filters and the LSTM start from their initial
  # state) against its error in the rest of the series (pipeline/startup.py, issue 24)
  startup_s: 2.0
