"""The DVC stages: thin scripts over the library (pipeline/)."""

# first: the CPU-dispatch pin must precede numpy, numba and torch (pipeline/reproducibility.py)
import pipeline  # noqa: F401
