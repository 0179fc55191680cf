"""The index maps of the arrays the compiled kernels share with their callers: theta (the
per-candidate filter parameters), the aux state, the diagnostics of run_manoeuvre, the error
statistics of batch_errors and the blocks of the work array."""

# indices into theta, the per-candidate filter parameter vector
(
    T_SIGMA_VY,
    T_SIGMA_R,
    T_SIGMA_AY,
    T_SIGMA_YAW,
    T_SIGMA_FY_FRONT,
    T_SIGMA_FY_REAR,
    T_ADAPT,
    T_TR,
    T_TR_LOW,
    T_R_MAX,
    T_SLOPE,
    T_P0_VY,
    T_P0_R,
    T_UKF_ALPHA,
    T_UKF_BETA,
    T_UKF_KAPPA,
    T_PSEUDO_SCALE,
    T_BAND_CLIP,
) = range(18)
N_THETA = 18

# aux state: hysteresis flags, step counter, previous inputs (steering as tan and cos)
A_FLAG_FRONT, A_FLAG_REAR, A_STEP, A_TAN_PREV, A_COS_PREV, A_VX_PREV = range(6)
N_AUX = 6

# diagnostics columns written by run_manoeuvre; the innovations are measurement minus the
# prior's predicted measurement (filterpy's `.y`), NaN for a force column of Y1 and for beta
# where no pseudo-measurement was fused
(
    D_BETA_STD,
    D_VY,
    D_YAW_RATE,
    D_FY_FRONT,
    D_FY_REAR,
    D_ADAPT_FRONT,
    D_ADAPT_REAR,
    D_INNOV_AY,
    D_INNOV_YAW_RATE,
    D_INNOV_FY_FRONT,
    D_INNOV_FY_REAR,
    D_INNOV_BETA,
) = range(12)
N_DIAG = 12
# the innovation block of the diagnostics, in measurement order (ay, r, Fy_f, Fy_r, beta)
D_INNOV = D_INNOV_AY
N_INNOV = 5

# per-(candidate, manoeuvre) error statistics written by batch_errors: the beta error (sums of
# squares, counts, maxima; all and in the non-linear range), the consistency sums (NIS = y'
# S^-1 y of each update, NEES of beta = e^2 / beta_std^2) and the sums of squared innovations
# per measurement (the measurement error of the TSBO cost; 0 for a force channel of Y1)
(
    E_SSE,
    E_N,
    E_SSE_NL,
    E_N_NL,
    E_MAX,
    E_MAX_NL,
    E_NIS,
    E_NEES,
    E_SSI_AY,
    E_SSI_YAW_RATE,
    E_SSI_FY_FRONT,
    E_SSI_FY_REAR,
) = range(12)
N_ERR = 12
# the squared-innovation block, in measurement order (ay, r, Fy_f, Fy_r)
E_SSI = E_SSI_AY

# row offsets of the blocks in the work array: sigma points (5 x 2), sigmas through h (5 x 4),
# S, S^-1, Gauss-Jordan scratch (4 x 8), gain K and cross-covariance (2 x 4), z, h(x) (EKF),
# R, zp (UKF), and the pseudo-measurement row (beta of the 5 sigma points, then the innovation
# in column W_PB_INNOV, kept there so that a causal caller can read it after the step).
# Indexing one array (no slices) keeps numba from creating reference-counted views in the hot
# loop.
W_SIG, W_SH, W_S, W_SI, W_GJ, W_K, W_PXZ, W_Z, W_H, W_R, W_ZP, W_PB = (
    0,
    5,
    10,
    14,
    18,
    22,
    24,
    26,
    27,
    28,
    29,
    30,
)
W_PB_INNOV = 5
WORK_ROWS = 31
WORK_COLS = 8
