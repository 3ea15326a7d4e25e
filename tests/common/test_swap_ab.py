"""The same-process A/B harness (bench/swap_ab.py): a swap reaches every binding of the
function, is put back after each epoch, and its outputs are compared with the original's."""

import pytest

from bench import swap_ab
import common.emulation.frontend as frontend
import common.propagation.body as body


def test_a_swap_reaches_every_binding_and_is_undone(tmp_path):
    original = body.body_responses_smoothed
    calls = tmp_path / "calls.txt"
    alt = tmp_path / "alt.py"
    alt.write_text(
        "from common.propagation.body import body_responses_smoothed as _orig\n"
        f"CALLS = {str(calls)!r}\n"
        "def body_responses_smoothed(*a, **k):\n"
        "    with open(CALLS, 'a') as fh:\n"
        "        fh.write('x')\n"
        "    return _orig(*a, **k)\n")
    spec = swap_ab.parse_swap(f"common.propagation.body.body_responses_smoothed={alt}:body_responses_smoothed")
    res = swap_ab.run([spec], anchors=4, epochs=4, warmup=1)
    # bound in body and, by a from-import, in the front end: both swapped, both put back
    assert {"common.propagation.body.body_responses_smoothed",
            "common.emulation.frontend.body_responses_smoothed"} <= set(res["bound_at"])
    assert body.body_responses_smoothed is original and frontend.body_responses_smoothed is original
    # the default room's links cross its victims: B called the replacement, and an exact
    # replacement leaves every fix as it was
    assert calls.exists() and len(calls.read_text()) > 0
    assert res["fixes"]["epochs_differing"] == 0 and res["fixes"]["fixed_a"] == res["fixes"]["fixed_b"] == 5
    for stage in swap_ab.STAGES:
        s = res["summary"][stage]
        assert s["a_mean_ms"] > 0 and s["b_mean_ms"] > 0 and len(res["times_ms"]["A"][stage]) == 4


def test_a_replacement_that_changes_results_shows(tmp_path):
    alt = tmp_path / "alt2.py"
    alt.write_text(
        "from common.propagation.channel import _phasors as _orig\n"
        "def _phasors(tau, f, block=64):\n"
        "    return _orig(tau + 1e-12, f, block)\n")       # every path 1 ps late: the fixes move
    spec = swap_ab.parse_swap(f"common.propagation.channel._phasors={alt}:_phasors")
    res = swap_ab.run([spec], anchors=4, epochs=3, warmup=1)
    assert res["fixes"]["epochs_differing"] > 0 and res["fixes"]["max_position_difference_m"] > 1e-6


def test_bad_swaps_are_clear_errors(tmp_path):
    with pytest.raises(Exception, match="MODULE.NAME=FILE:NAME"):
        swap_ab.parse_swap("no-equals-sign")
    with pytest.raises(Exception, match="no file"):
        swap_ab.parse_swap(f"a.b={tmp_path / 'missing.py'}:f")
    empty = tmp_path / "empty.py"
    empty.write_text("")
    with pytest.raises(SystemExit, match="has no f"):
        swap_ab.load_swaps([swap_ab.parse_swap(f"common.propagation.channel._phasors={empty}:f")])
