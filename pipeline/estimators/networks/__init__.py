"""Data-driven sideslip estimators (paper section 3): a feed-forward network and an LSTM.

Four estimators differ only by configuration: ``ffnn`` and ``rnn`` read input set I1 (vx, ax,
ay, yaw_rate, delta), ``ffnn_tyre`` and ``rnn_tyre`` read I2 (I1 plus the 12 wheel forces).
Inputs are min-max normalised to [0, 1] with the training set's range; the target beta is
standardised with the training set's mean and standard deviation (beta in radians is ~0.05,
and an MSE on that scale makes Xavier-initialised outputs start orders of magnitude off).

A trained network is a folder ``models/networks/<name>/`` with ``spec.json`` (architecture,
input set, normalisation, the LowPass spec, the window) and ``weights.pt`` (the state dict).
``predict`` takes a cleaned, unfiltered canonical frame and applies the stored low-pass itself,
so a new log is seen exactly as the training data was.

``beta_std`` is NaN unless the spec carries an uncertainty calibration
(pipeline/estimators/uncertainty.py): then it is the spread of seeded MC-dropout passes, scaled
and floored as fitted on the validation set. ``beta_hat`` is always the eval-mode forward pass.

The package's modules, each importing at run time only those before it: ``variants`` (the estimators,
their input sets, the paper's architectures), ``modules`` (the torch modules), ``mirror``
(mirror symmetry, Antisymmetric), ``spec`` (NetworkSpec, build_module, normalisation),
``inference`` (TrainedNetwork, MC dropout), ``storage`` (the network folder), ``runtime``
(torch settings), ``stepper`` (NetworkStep). Import from the package.
"""

from __future__ import annotations

from pipeline.estimators.networks.inference import (
    MC_CHUNK_ROWS,
    PREDICT_CHUNK,
    DropoutPasses,
    TrainedNetwork,
)
from pipeline.estimators.networks.mirror import (
    MIRROR_WHEELS,
    ODD_CHANNELS,
    Antisymmetric,
    mirror_channel,
    mirror_map,
    mirror_raw,
)
from pipeline.estimators.networks.modules import (
    FFNN,
    LSTM_ACTIVATIONS,
    ActivationLSTM,
    FastDropout,
    LSTMNet,
    LSTMState,
    n_parameters,
)
from pipeline.estimators.networks.runtime import configure_torch, default_device
from pipeline.estimators.networks.spec import (
    LSTM_MODES,
    SPEC_FORMAT,
    NetworkSpec,
    build_module,
    fit_normalisation,
    frame_inputs,
    normalise,
    padded_windows,
    paper_spec,
)
from pipeline.estimators.networks.stepper import NetworkStep
from pipeline.estimators.networks.storage import (
    SPEC_FILE,
    WEIGHTS_FILE,
    load_network,
    save_network,
    save_spec,
)
from pipeline.estimators.networks.variants import (
    HYBRID_VARIANTS,
    INPUT_SETS,
    KINDS,
    PAPER_DROPOUT,
    PAPER_HIDDEN,
    PAPER_WINDOW,
    UKF_FEATURES_Y1,
    UKF_FEATURES_Y2,
    VARIANTS,
    Variant,
    variant,
)

__all__ = [
    "FFNN",
    "DropoutPasses",
    "FastDropout",
    "HYBRID_VARIANTS",
    "UKF_FEATURES_Y1",
    "UKF_FEATURES_Y2",
    "INPUT_SETS",
    "LSTMNet",
    "ActivationLSTM",
    "Antisymmetric",
    "NetworkStep",
    "mirror_map",
    "mirror_raw",
    "NetworkSpec",
    "TrainedNetwork",
    "VARIANTS",
    "build_module",
    "configure_torch",
    "default_device",
    "fit_normalisation",
    "frame_inputs",
    "load_network",
    "normalise",
    "padded_windows",
    "paper_spec",
    "save_network",
    "save_spec",
    "variant",
    "KINDS",
    "LSTM_ACTIVATIONS",
    "LSTM_MODES",
    "LSTMState",
    "MC_CHUNK_ROWS",
    "MIRROR_WHEELS",
    "ODD_CHANNELS",
    "PAPER_DROPOUT",
    "PAPER_HIDDEN",
    "PAPER_WINDOW",
    "PREDICT_CHUNK",
    "SPEC_FILE",
    "SPEC_FORMAT",
    "WEIGHTS_FILE",
    "Variant",
    "mirror_channel",
    "n_parameters",
]
