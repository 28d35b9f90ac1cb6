"""Test-suite configuration.

Tests marked ``processes`` start processes of their own (live teams, dask clusters, CPU
hogs). Under pytest-xdist (``-n``) they all run on one worker, one at a time, while the
other workers share the in-process tests: two live teams would only fight for the cores.

Hypothesis draws new examples on every local run (so new failures can surface), but CI
(where the ``CI`` variable is set) runs a fixed, derandomised set so that a run is
reproducible: a red CI is a real regression, not a lucky draw.
"""

import os

import pytest
from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("dev", print_blob=True)
settings.load_profile("ci" if os.environ.get("CI") else "dev")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.get_closest_marker("processes") is not None:
            item.add_marker(pytest.mark.xdist_group("processes"))
