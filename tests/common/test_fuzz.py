"""Every decoder and queryable parser on hostile input (bench/_fuzz_cases.py): it returns or
raises its documented error, never anything else.  ``bench/fuzz.py`` runs 100 000 inputs."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings

from bench._fuzz_cases import TARGETS


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_no_input_crashes(name):
    strategy, fn = TARGETS[name]

    @settings(max_examples=1000, deadline=None, database=None, derandomize=True,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(strategy)
    def run(x):
        fn(x)

    run()
