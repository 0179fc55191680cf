"""Suite-wide pytest hooks."""

from __future__ import annotations


def pytest_collection_modifyitems(config, items) -> None:
    """The end-to-end DAG runs (marked slow) first: with a test file per xdist worker, the
    longest files must start at once, or the suite waits on one that began last."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)
