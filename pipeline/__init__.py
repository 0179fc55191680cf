"""The sideslip-estimation library (docs in README.md and docs/)."""

from pipeline.reproducibility import pin_cpu_dispatch, use_numba_cache

# before numpy, numba or torch load: their CPU dispatch is chosen at import (reproducibility.py)
pin_cpu_dispatch()
use_numba_cache()
