"""Compiled EKF / UKF kernels for the single-track model (numba).

The four estimators share one step function (`step`): `is_ukf` picks the EKF or UKF
propagation, `nz` the measurement set (2: Y1, 4: Y2 with the Eq. 6 adaptation). The modules,
each importing only those before it: `layout` (the index maps of the arrays the kernels share
with their callers: theta, aux, diagnostics, error statistics, the work array), `linalg` (the
inlined Gauss-Jordan inverse, divergence test and Merwe sigma points), `step` (one filter step
and the Eq. 6 adaptation), `pseudo` (the pseudo-measurement update of sideslip), `run` (a whole
manoeuvre, and the causal step of a deployed filter), `batch` (many candidates on many
manoeuvres in parallel, the tuning inner loop). Import from the module that defines a name.
"""
