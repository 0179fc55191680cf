# The smoke-test profile: the whole DAG in about a minute per stage group on two cores.
# Deep-merged over params.yaml by tests/test_e2e_smoke.py (and usable by hand the same way:
# python -m stages.profile tiny).
simulate:
  n_manoeuvres: 24
  type_mix:               # 5 of a type puts one in test and one in validation
    lane_change: 5
    slalom: 5
    random_steer: 2
    j_turn: 5
    spiral: 2
    braking_in_turn: 2
    skidpad: 2
    track_lap: 1
  powered_test_manoeuvres: 6   # the held-out powered campaign's path, not its power
tune:
  n_stage1: 5
  n_stage2: 4
  n_stage1_tyre: 5
  n_stage2_tyre: 4
  n_startup: 3
  n_startup_stage2: 2
  top_k_validation: 2
  log_trials: true
search:
  budget: tiny
evaluate:
  bootstrap_resamples: 200
hybrid:
  fusion:
    n_stage1: 4
    n_stage2: 3
    n_startup: 3
    n_startup_stage2: 2
gate:
  min_manoeuvres: 3   # the tiny test set holds 3-4 manoeuvres: enough to pair, not to trust
