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


@pytest.mark.parametrize("params", [{"limit": "1\x1f"}, {"since": "³"}, {"limit": "\x1e7", "since": "\U000fec57"},
                                    {"since": "9" * 19}, {"since": " 12"}, {"since": "-5", "limit": "0"}])
def test_history_parameters_found_by_the_fuzz_bench(params):
    """Inputs bench/fuzz.py found (int() refuses what str.isdigit() and strip() let through)."""
    from robot.node import HISTORY_PAGE, history_params
    since, limit = history_params(params)
    assert since >= -1 and 1 <= limit <= HISTORY_PAGE
