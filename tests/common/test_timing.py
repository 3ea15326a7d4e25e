"""The radio's timing derived from the site: known answers and the scenario's checks."""

from importlib import resources

import numpy as np
import pytest

from common.edge.scenario import ScenarioError, default_scenario, parse_scenario
from common.propagation.channel import C_M_S, IEEE_802_15_4A, Room
from common.propagation.radio import RadioConfig
from common.propagation.timing import auto_period_s, diffuse_tail_s, latest_reflection_s, site_timing

SILENT = Room((10.0, 10.0, 3.0), (0.0, 0.0, 0.0), {k: 0.0 for k in ("x0", "x1", "y0", "y1", "z0", "z1")})
DEFAULT_TOML = resources.files("common").joinpath("data", "default_site.toml").read_text()


def test_free_space_needs_the_guard_and_the_longest_link():
    # one anchor, one point 5 m away, no multipath: 3 ns + 16.68 ns -> the 20 ns grid step
    t = site_timing(np.zeros((1, 3)), np.array([[3.0, 4.0, 0.0]]), SILENT, None, -3.0, 3e-9, 1.3e-9, 10e9)
    assert t.longest_link_m == pytest.approx(5.0)
    assert t.tail_s == 0.0
    assert t.min_symbol_period_s == pytest.approx(3e-9 + 5.0 / C_M_S)
    assert t.symbol_period_s == pytest.approx(20e-9)
    assert t.spread_m == 0.0 and t.acquisition_step_symbols == 0.5 and t.acquisition_steps == 1


def test_a_strong_floor_bounce_extends_the_tail_by_its_excess_delay():
    room = Room((10.0, 10.0, 3.0), (0.0, 0.0, 0.0), {**SILENT.reflection, "z0": -0.9})
    a, p = np.array([[0.0, 0.0, 1.0]]), np.array([[4.0, 0.0, 1.0]])
    bounce = np.hypot(4.0, 2.0) / C_M_S              # image of the anchor at z = -1
    assert latest_reflection_s(a, p, room, 12.0) == pytest.approx(bounce)
    t = site_timing(a, p, room, None, -3.0, 3e-9, 1.3e-9, 10e9)
    assert t.tail_s == pytest.approx(bounce - 4.0 / C_M_S)
    # a weak one (-0.1 at 4.5 m against 4 m: -20 dB) does not count at a 12 dB floor
    weak = Room((10.0, 10.0, 3.0), (0.0, 0.0, 0.0), {**SILENT.reflection, "z0": -0.1})
    assert site_timing(a, p, weak, None, -3.0, 3e-9, 1.3e-9, 10e9).tail_s == 0.0


def test_the_diffuse_tail_grows_with_the_floor_and_the_channel():
    cm1, cm2 = IEEE_802_15_4A["CM1"], IEEE_802_15_4A["CM2"]
    t15, t20, t25 = (diffuse_tail_s(cm1, -3.0, 1.3e-9, f) for f in (15, 20, 25))
    assert 0 <= t15 < t20 < t25
    # CM2 spreads the same energy thinner (less power per pulse at first) but decays more slowly
    assert diffuse_tail_s(cm2, -3.0, 1.3e-9, 25) > t25
    assert diffuse_tail_s(cm1, -13.0, 1.3e-9, 20) < t20            # less diffuse energy, shorter tail
    assert diffuse_tail_s(None, -3.0, 1.3e-9, 20) == 0.0


def test_auto_period_is_whole_samples_on_the_grid():
    for need in (1e-9, 53.4e-9, 60e-9, 163.99e-9):
        ts = auto_period_s(need, 10e9)
        assert ts >= need - 1e-15 and round(ts * 1e9) % 10 == 0
        RadioConfig(fs_hz=10e9, symbol_period_s=ts)               # carrier cycles and samples whole


def test_acquisition_grid_covers_a_period_inside_the_free_part():
    t = default_scenario().site_timing
    assert 0 < t.acquisition_step_symbols * t.symbol_period_s <= t.free_s + 1e-15
    assert 2 * t.acquisition_steps * t.acquisition_step_symbols >= 1 - 1e-9


def test_the_default_site_derives_60_ns():
    sc = default_scenario()
    assert sc.radio.symbol_period_s == pytest.approx(60e-9)
    assert sc.radio.config().symbol_period_s == pytest.approx(60e-9)
    p = sc.receiver_params()
    assert p.acquisition_steps == sc.site_timing.acquisition_steps


BIG = DEFAULT_TOML.replace("size_m = [6.0, 6.0, 3.0]", "size_m = [30.0, 30.0, 3.0]").replace(
    "[0.5, 3.0]]", "[0.5, 3.0], [29.0, 29.0]]")


def test_a_large_room_gets_a_longer_period_and_refuses_a_short_one():
    sc = parse_scenario(BIG)
    far = sc.site_timing.longest_link_m
    assert far > 35
    assert sc.radio.symbol_period_s >= 3e-9 + far / C_M_S
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(BIG.replace('symbol_period_s = "auto"', "symbol_period_s = 60e-9"))
    msg = str(exc.value)
    assert "radio.symbol_period_s = 6e-08" in msg and "needs at least" in msg and "18 m short" in msg


def test_tdma_slots_must_fit_the_epoch():
    text = DEFAULT_TOML.replace("rate_hz = 10.0", "rate_hz = 100.0").replace("n_symbols = 16", "n_symbols = 1024")
    with pytest.raises(ScenarioError, match="TDMA slots"):
        parse_scenario(text.replace("pulse = 3", "pulse = 3\nslot = 200"))
