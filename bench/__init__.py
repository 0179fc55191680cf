"""Benchmark scripts: each bench_<topic>.py has run() -> dict of named figures."""
