"""Test-suite configuration.

Hypothesis draws new examples on every local run (so new failures can surface), but CI
(where the ``CI`` variable is set) runs a fixed, derandomised set so that a run is
reproducible: a red CI is a real regression, not a lucky draw.
"""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("dev", print_blob=True)
settings.load_profile("ci" if os.environ.get("CI") else "dev")
