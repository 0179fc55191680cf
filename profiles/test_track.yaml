# The proving ground as rough as a test track (issue 24, docs/realism.md): a real car's sensors,
# tyre-road friction from wet to dry, the estimators given a spec sheet's vehicle parameters
# rather than the simulated car's, and the compensations the field applies. Deep-merged over
# params.yaml (python -m stages.profile test_track); stack it with tiny for a quick look
# (python -m stages.profile tiny && python -m stages.profile test_track). Every stage reruns.
simulate:
  sensors: test_track   # vibration, tunnel-mounted IMU, bias drift, CAN 25 ms late, ABS vx, dropouts
  mu_mean: 0.78         # mu uniform in 0.51-1.05 across runs: wet asphalt to dry
  mu_spread: 0.27
vehicle:                # a spec sheet's values; the simulated saloon: 1970 kg, 3498 kg m^2, 1.47 / 1.41 m
  mass: 1850.0          # kg, kerb weight: without driver and instrumentation (-6 %)
  izz: null             # unknown: approximated as mass lf lr = 3836 kg m^2 (+10 %)
  lf: 1.43              # m, the brochure's axle load split (-4 cm); the wheelbase is exact
  lr: 1.45
compensate:             # what the test_track sensors need undone (pipeline/compensation.py)
  # off: on this campaign the estimate (vx against ax) is biased by the ABS speed's braking
  # slip and by cornering (-0.11 s against the true +0.025 s on the tiny campaign, docs/realism.md)
  can_latency: false
  lever_arm: true
  imu_position: [-0.45, -0.15]  # m, as mounted (the tunnel behind the front seats)
  roll: true
  roll_gradient_deg_per_g: 3.5  # a saloon's; the simulated one rolls 3.7 deg/g
