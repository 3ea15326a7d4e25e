"""Each stage of the receiver on its own, against known answers (no frames where none are needed)."""

import dataclasses

import numpy as np
import pytest

from common.edge.detector_file import default_detector
from common.estimation.fixing import Solver, best_inside_prior, first_fix, rms_residual
from common.estimation.judging import judge_links, settle
from common.estimation.links import LinkMeasurements, LinkStats, measure_links
from common.estimation.params import EpochGeometry, Prior, ReceiverParams, check_prior
from common.estimation.receiver import process_epoch
from common.estimation.toa import get_estimator
from common.emulation.frontend import simulate_epoch
from common.edge.pulse_library import load_pulse_set
from common.propagation.channel import C_M_S, Clock, Room
from common.propagation.radio import AnchorPulse, RadioConfig, anchor_symbols, toa_context

H = 0.1
ROOM = Room()
BOUNDS = (ROOM.lo, ROOM.hi)
ANCHORS = np.array([[0.1, 0.1, 2.9], [5.9, 0.1, 2.9], [0.1, 5.9, 2.9], [5.9, 5.9, 2.9], [3.0, 5.9, 2.9]])
ROBOT = np.array([2.0, 3.6, H])
BIAS_M = 1.7
DETECTOR = default_detector()
PARAMS = ReceiverParams()


def geometry(n=5):
    return EpochGeometry(ANCHORS[:n], np.zeros(n), None, H, BOUNDS)


def exact_rho(n=5, robot=ROBOT):
    return np.linalg.norm(ANCHORS[:n] - robot, axis=1) + BIAS_M


def clear_stats(geo, robot=ROBOT, extra_db=None):
    """Stats of links that read exactly free space at the robot (``extra_db`` adds attenuation)."""
    out = []
    for i in range(geo.n):
        _, amp = geo.expected_amplitude(i, robot)
        att = -20 * np.log10(amp) + (0.0 if extra_db is None else extra_db[i])
        out.append(LinkStats(att, 0.85, 0.3))
    return tuple(out)


def measurements(rho, stats, geo):
    return LinkMeasurements(rho / C_M_S + geo.tx_times_s, stats)


def test_receiver_params_are_checked_and_name_the_field():
    assert PARAMS.inconsistent_rms_m == pytest.approx(0.009)
    with pytest.raises(ValueError, match="early_m"):
        ReceiverParams(early_m=-1.0)
    with pytest.raises(ValueError, match="wild_rms_m"):
        ReceiverParams(wild_rms_m=float("nan"))
    with pytest.raises(ValueError, match="range_sigma_m"):
        ReceiverParams(range_sigma_m=0.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        PARAMS.nlos_att_db = 3.0


def test_epoch_geometry_known_answers_and_shape_errors():
    g = EpochGeometry(np.array([[0.0, 0, 0], [3.0, 4.0, 0]]), [0.0, 1e-9], [1.0, 2.0], None, None)
    assert g.n == 2 and g.need == 4 and np.array_equal(g.tx_gains, [1.0, 2.0])
    assert g.expected_amplitude(1, np.zeros(3)) == pytest.approx((5.0, 2.0 / 5.0))
    assert EpochGeometry(ANCHORS, np.zeros(5), None, H, BOUNDS).need == 3
    with pytest.raises(ValueError, match="shape"):
        EpochGeometry(np.zeros((3, 2)), np.zeros(3), None, H, BOUNDS)
    with pytest.raises(ValueError, match="one value per anchor"):
        EpochGeometry(ANCHORS, np.zeros(4), None, H, BOUNDS)


def test_check_prior_accepts_a_centre_and_radius_and_refuses_the_rest():
    p = check_prior((ROBOT, 0.5))
    assert isinstance(p, Prior) and p.holds(ROBOT + [0.3, 0.3, 0]) and not p.holds(ROBOT + [0.4, 0.4, 0])
    assert check_prior(None) is None
    for bad in ((ROBOT[:2], 1.0), (ROBOT, -1.0), (ROBOT * np.nan, 1.0)):
        with pytest.raises(ValueError, match="prior"):
            check_prior(bad)


def test_first_fix_of_consistent_links_uses_them_all():
    geo = geometry()
    rho = exact_rho()
    first = first_fix(Solver(geo, rho, PARAMS), measurements(rho, clear_stats(geo), geo), None)
    assert first.wild_link is None and first.used.all()
    assert np.linalg.norm(first.fix.position_m - ROBOT) < 1e-6 and first.fix.bias_m == pytest.approx(BIAS_M)


@pytest.mark.parametrize("k", range(5))
def test_first_fix_leaves_out_a_link_metres_late(k):
    geo = geometry()
    rho = exact_rho()
    rho[k] += 3.0
    extra = np.zeros(5)
    extra[k] = 15.0                       # the body hiding its direct path leaves it weak
    solver = Solver(geo, rho, PARAMS)
    assert rms_residual(solver.solve(np.ones(5, bool))) > PARAMS.wild_rms_m   # the situation
    first = first_fix(solver, measurements(rho, clear_stats(geo, extra_db=extra), geo), None)
    assert first.wild_link == k and first.used.sum() == 4 and not first.used[k]
    assert np.linalg.norm(first.fix.position_m - ROBOT) < 1e-6


def test_a_prior_ranks_the_hypotheses_and_never_invents_one():
    # four links at known height: each three-link subset fits exactly; the prior only
    # ranks those hypotheses (tests/common/test_receiver.py has links where it decides)
    geo = geometry(4)
    rho = exact_rho(4)
    rho[2] += 4.0
    solver = Solver(geo, rho, PARAMS)
    assert rms_residual(solver.solve(np.ones(4, bool))) > PARAMS.wild_rms_m
    links = measurements(rho, (None,) * 4, geo)
    near = first_fix(solver, links, check_prior((ROBOT + [0.05, 0.0, 0.0], 0.5)))
    assert near.wild_link == 2 and np.linalg.norm(near.fix.position_m - ROBOT) < 1e-6
    far = first_fix(solver, links, check_prior((ROBOT + [2.5, 2.0, 0.0], 0.1)))
    plain = first_fix(solver, links, None)
    assert far.wild_link == plain.wild_link and np.array_equal(far.fix.position_m, plain.fix.position_m)
    alt = best_inside_prior(solver, check_prior((ROBOT, 0.5)))
    assert alt is not None and not alt[2] and alt.sum() == 3
    assert best_inside_prior(solver, check_prior((ROBOT + [2.5, 2.0, 0.0], 0.1))) is None


def test_judging_scores_every_link_against_the_fix_of_the_others():
    geo = geometry()
    rho = exact_rho()
    links = measurements(rho, clear_stats(geo), geo)
    solver = Solver(geo, rho, PARAMS)
    start = solver.solve(np.ones(5, bool))
    fix, feats = judge_links(solver, links, np.ones(5, bool), start, DETECTOR)
    assert np.linalg.norm(fix.position_m - ROBOT) < 1e-6
    for ft in feats:
        assert abs(ft.excess_att_db) < 1e-6 and abs(ft.excess_delay_m) < 1e-6
        assert not ft.human
    # a link with no usable response is not judged
    links = measurements(rho, clear_stats(geo)[:4] + (None,), geo)
    _, feats = judge_links(solver, links, np.ones(5, bool), start, DETECTOR)
    assert feats[4] is None and all(f is not None for f in feats[:4])


def test_a_link_whose_direct_path_the_plans_walls_put_under_the_budget_is_not_judged():
    # 0.3 m of concrete on the plan between the robot and anchors 0 and 2: with a link
    # budget that leaves their planned first path under the receivable threshold they are
    # not judged; the clear links are; with no budget (or no plan) every link is
    from common.propagation.scene import Scene, Slab
    wall = Slab(material="concrete", p0=(1.0, 0.0), p1=(1.0, 6.0), height=3.0, thickness=0.3)
    geo = EpochGeometry(ANCHORS, np.zeros(5), None, H, BOUNDS, plan=Scene(slabs=(wall,)))
    f = np.linspace(3.5e9, 10e9, 64)
    _, loss = geo.plan_link_view(f, np.repeat(ROBOT[None], 5, axis=0))
    assert np.all(loss[[0, 2]] > 20) and np.all(loss[[1, 3, 4]] == 0)
    rho = exact_rho()
    links = dataclasses.replace(measurements(rho, clear_stats(geo), geo),
                                transfers=tuple((f, np.ones(f.size, complex)) for _ in range(5)))
    d = np.linalg.norm(ANCHORS - ROBOT, axis=1)
    # a budget that puts the crossing links 3 dB under the threshold and the others well over
    edge_db = PARAMS.judge_min_snr_db + 20 * np.log10(d[[0, 2]]).max() + loss[[0, 2]].min()
    for budget, want in ((edge_db - 3.0, [False, True, False, True, True]),
                         (edge_db + 3.0, [True] * 5), (None, [True] * 5)):
        params = dataclasses.replace(PARAMS, budget_1m_db=budget)
        solver = Solver(geo, rho, params)
        _, feats = judge_links(solver, links, np.ones(5, bool), solver.solve(np.ones(5, bool)), DETECTOR)
        assert [ft.judged for ft in feats] == want, budget
    no_plan = geometry()
    solver = Solver(no_plan, rho, dataclasses.replace(PARAMS, budget_1m_db=edge_db - 3.0))
    _, feats = judge_links(solver, links, np.ones(5, bool), solver.solve(np.ones(5, bool)), DETECTOR)
    assert all(ft.judged for ft in feats)


def test_settling_drops_a_link_through_a_body_and_keeps_the_clear_ones():
    geo = geometry()
    rho = exact_rho()
    rho[1] += 0.6                         # a body's diffracted path: late and weak
    extra = np.zeros(5)
    extra[1] = 14.0
    links = measurements(rho, clear_stats(geo, extra_db=extra), geo)
    solver = Solver(geo, rho, PARAMS)
    out = settle(solver, links, np.ones(5, bool), solver.solve(np.ones(5, bool)), DETECTOR)
    assert not out.used[1] and out.used.sum() == 4
    assert np.linalg.norm(out.fix.position_m - ROBOT) < 1e-6
    assert out.features[1].excess_att_db == pytest.approx(14.0, abs=0.5)
    assert len(out.rounds) == 2 and out.rounds[0].all() and np.array_equal(out.rounds[1], out.used)


def test_measure_links_on_clean_free_space_links_finds_the_direct_path():
    cfg = dataclasses.replace(RadioConfig(), channel_model="none", image_order=0)
    ps = load_pulse_set(4)
    pulses = [AnchorPulse(ps, i) for i in range(4)]
    codes = [anchor_symbols(cfg.n_symbols, 1000 + i) for i in range(4)]
    ctx = [toa_context(p, c, cfg, ps.basis.duration_s) for p, c in zip(pulses, codes)]
    frames, delays = simulate_epoch(np.random.default_rng(0), ROBOT, ANCHORS[:4], pulses, codes, cfg, None, None,
                                    Clock(3e-9, 0.0), n0=0.0)
    links = measure_links(frames, ctx, get_estimator("dt_leading_edge"), cfg, DETECTOR)
    assert np.all(np.abs(links.toas_s - 3e-9 - delays) < 5e-12)          # 1.5 mm noise-free
    geo = EpochGeometry.of(ANCHORS[:4], np.full(4, 3e-9), cfg, H, BOUNDS)
    for i, st in enumerate(links.stats):
        _, amp = geo.expected_amplitude(i, ROBOT)
        assert abs(st.att_raw_db + 20 * np.log10(amp)) < 1.0             # free space reads free space
    # the trace of a whole epoch holds the same measurements and the settling rounds
    res = process_epoch(frames, ctx, geo, get_estimator("dt_leading_edge"), cfg, DETECTOR, trace=True)
    assert np.array_equal(res.trace.links.toas_s, links.toas_s) and res.trace.links.stats == links.stats
    assert res.trace.rounds[0].all() and np.array_equal(res.trace.rounds[-1], res.used)
    assert np.linalg.norm(res.fix.position_m - ROBOT) < 0.005
    assert process_epoch(frames, ctx, geo, get_estimator("dt_leading_edge"), cfg, DETECTOR).trace is None


EIGHT = np.array([[0.1, 0.1, 2.9], [5.9, 0.1, 0.3], [0.1, 5.9, 1.5], [5.9, 5.9, 2.9], [3.0, 5.9, 0.4],
                  [3.0, 0.1, 2.5], [0.1, 3.0, 0.8], [5.9, 3.0, 2.0]])


@pytest.mark.parametrize("late", [(1, 4), (0, 2, 6)])
def test_several_blocked_links_are_left_out_together(late):
    # a body beside the robot hides two or three links at once, each metres late and
    # attenuated: the largest subset that agrees with itself is the clear links
    geo = EpochGeometry(EIGHT, np.zeros(8), None, H, BOUNDS)
    rho = np.linalg.norm(EIGHT - ROBOT, axis=1) + BIAS_M
    extra = np.zeros(8)
    for i, d in zip(late, (2.1, 3.4, 1.6)):
        rho[i] += d
        extra[i] = 15.0
    links = measurements(rho, clear_stats(geo, extra_db=extra), geo)
    first = first_fix(Solver(geo, rho, PARAMS), links, None)
    assert first.fix is not None
    assert np.linalg.norm(first.fix.position_m - ROBOT) < 1e-6
    assert set(np.flatnonzero(~first.used)) == set(late)
    assert first.all_links_rms_m > PARAMS.wild_rms_m


def test_the_subset_search_is_bounded():
    from common.estimation.fixing import largest_consistent_subset
    geo = EpochGeometry(EIGHT, np.zeros(8), None, H, BOUNDS)
    rho = np.linalg.norm(EIGHT - ROBOT, axis=1) + BIAS_M
    rho[[0, 2, 6]] += (2.1, 3.4, 1.6)
    links = measurements(rho, clear_stats(geo), geo)
    solver = Solver(geo, rho, PARAMS)
    # with two links out tried only (28 subsets), no consistent subset is found in budget
    assert largest_consistent_subset(solver, links, None, budget=28) is None
    assert largest_consistent_subset(solver, links, None, budget=200) is not None


def test_a_wall_on_the_plan_is_taken_off_the_range_and_the_features():
    from common.estimation.receiver import planned_ranges
    from common.propagation.scene import Scene, Slab
    from common.estimation.links import linear_delay_m
    from common.propagation.materials import slab_transmission
    wall = Slab(material="concrete", p0=(1.0, 0.0), p1=(1.0, 6.0), height=3.0, thickness=0.2)
    plan = Scene(slabs=(wall,))
    geo = EpochGeometry(ANCHORS, np.zeros(5), None, H, BOUNDS, plan=plan)
    crossing = [i for i in range(5) if (ANCHORS[i, 0] - 1.0) * (ROBOT[0] - 1.0) < 0]
    assert crossing == [0, 2]
    f = np.linspace(3.5e9, 10e9, 64)
    rho = exact_rho()
    hs = geo.plan_responses(f, ROBOT)
    delayed = rho + np.array([0.0 if h is None else linear_delay_m(f, h) for h in hs])
    links = measurements(delayed, clear_stats(geo), geo)
    prior = Prior(ROBOT, 1.0)
    assert np.allclose(planned_ranges(geo, links, PARAMS, prior), rho, atol=1e-9)
    # a link whose transfer function is the wall's reads as free space once the plan is divided out
    h = slab_transmission(f, "concrete", 0.2, cos_incidence=0.9)
    st = LinkMeasurements(np.zeros(1), (LinkStats(10.0, 0.5, 0.0),), ((f, h),)).stats_against(0, h)
    assert st.att_raw_db == pytest.approx(0.0, abs=1e-9) and st.phase_nl_rad == pytest.approx(0.0, abs=1e-9)


def test_an_opaque_slab_on_the_plan_predicts_nothing():
    # a metal door lets nothing through: what arrives went round it, so the plan has no
    # prediction for the link (and no NaN reaches the ranges)
    from common.estimation.receiver import planned_ranges
    from common.propagation.scene import Scene, Slab
    door = Slab(kind="door", material="metal", p0=(1.0, 0.0), p1=(1.0, 6.0), height=3.0, thickness=0.005)
    geo = EpochGeometry(ANCHORS, np.zeros(5), None, H, BOUNDS, plan=Scene(slabs=(door,)))
    f = np.linspace(3.5e9, 10e9, 64)
    assert geo.plan_responses(f, ROBOT) == [None] * 5
    rho = exact_rho()
    out = planned_ranges(geo, measurements(rho, clear_stats(geo), geo), PARAMS, Prior(ROBOT, 1.0))
    assert np.all(np.isfinite(out)) and np.allclose(out, rho)
