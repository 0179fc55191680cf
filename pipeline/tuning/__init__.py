"""Bayesian tuning of the filters (TSBO) and hyper-parameter search of the networks."""
