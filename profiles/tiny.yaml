# The smoke-test profile: the whole DAG in about a minute per stage group on two cores.
# Deep-merged over params.yaml by tests/test_e2e_smoke.py (and usable by hand the same way:
# python -m stages.profile tiny).
simulate:
  n_manoeuvres: 16
  type_mix:
    lane_change: 2
    slalom: 2
    random_steer: 2
    j_turn: 3
    spiral: 2
    braking_in_turn: 2
    skidpad: 2
    track_lap: 1
