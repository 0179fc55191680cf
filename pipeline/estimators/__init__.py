"""Sideslip estimators: model-based filters and data-driven networks behind one protocol."""
