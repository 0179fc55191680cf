"""Readers and writers: vendor log formats in, canonical Parquet out."""
