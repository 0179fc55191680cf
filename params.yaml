# Every tunable number of the pipeline, one section per stage. Defaults follow the paper
# (Bertipaglia et al., reference/paper.md) unless a comment says otherwise.
seed: 20221

vehicle:              # paper section 2.3 (BMW 3 series)
  mass: 1970.0        # kg
  izz: 3498.0         # kg m^2
  lf: 1.47            # m, CG to front axle
  lr: 1.41            # m, CG to rear axle

simulate:             # the built-in synthetic proving ground (pipeline/sim)
  out_dir: data/raw/proving_ground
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

ingest:
  log_dir: data/raw/proving_ground
  channel_map: config/channel_maps/proving_ground.yaml
  catalogue: catalogue.csv        # file next to the logs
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

filter:
  mode: zero_phase                # zero_phase (paper) or causal
  cutoff_hz: 5.0
  numtaps: 51                     # FIR length; causal mode delays by (numtaps-1)/2 samples = 0.25 s
  window: hamming

split:
  train: 0.75
  val: 0.15
  test: 0.10

gate:                 # the regression gate (python -m stages.gate): a KPI regresses when
  relative: 0.05      # new > old * (1 + relative) + absolute
  absolute: 0.01      # deg
