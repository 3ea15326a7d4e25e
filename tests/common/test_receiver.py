"""One receiver epoch on emulated frames: blocked links stay out of the fix."""

import numpy as np
import pytest

from common.propagation.channel import C_M_S, Clock, Room
from common.estimation.position import GeometryError, locate
from common.edge.pulse_library import load_pulse_set
from common.propagation.radio import AnchorPulse, RadioConfig, anchor_symbols, build_link, toa_context
from common.edge.detector_file import default_detector
from common.emulation.frontend import simulate_epoch
from common.estimation.params import EpochGeometry
from common.estimation.receiver import process_epoch
from common.propagation.scene import Body, Scene, Slab, link_response, path_response
from common.estimation.toa import ToaEstimate, get_estimator

ROOM = Room()
H = 0.1
ANCHORS = np.array([[0.1, 0.1, 2.9], [5.9, 0.1, 2.9], [0.1, 5.9, 2.9], [5.9, 5.9, 2.9], [3.0, 5.9, 2.9]])
ROBOT = np.array([2.0, 3.6, H])
CFG = RadioConfig()
GEO5 = EpochGeometry.of(ANCHORS, np.zeros(5), CFG, H, (ROOM.lo, ROOM.hi))
GEO4 = EpochGeometry.of(ANCHORS[:4], np.zeros(4), CFG, H, (ROOM.lo, ROOM.hi))
DETECTOR = default_detector()


@pytest.fixture(scope="module")
def rig():
    ps = load_pulse_set(8)
    pulses = [AnchorPulse(ps, i) for i in range(5)]
    codes = [anchor_symbols(CFG.n_symbols, 1000 + i) for i in range(5)]
    ctx = [toa_context(p, c, CFG, ps.basis.duration_s) for p, c in zip(pulses, codes)]
    return pulses, codes, ctx


def body_on_link(k: int, r: float = 0.8, robot=ROBOT) -> Scene:
    u = (ANCHORS[k, :2] - robot[:2]) / np.linalg.norm(ANCHORS[k, :2] - robot[:2])
    at = robot[:2] + r * u
    return Scene(bodies=(Body(id="v", position=tuple(at), posture="standing",
                              heading_deg=float(np.degrees(np.arctan2(u[0], -u[1])))),))


def epoch(rig, scene, seed, estimator=None):
    pulses, codes, ctx = rig
    rng = np.random.default_rng(seed)
    frames, _ = simulate_epoch(rng, ROBOT, ANCHORS, pulses, codes, CFG, ROOM, scene, Clock(4e-9, 0.0),
                               snr_db=20.0, diffuse_seed=seed)
    return process_epoch(frames, ctx, GEO5, estimator or get_estimator("dt_leading_edge"), CFG, DETECTOR)


def test_only_the_blocked_link_is_obstructed_in_the_scene():
    # a body on the link to anchor 0 stands behind the robot for the steep link to
    # anchor 4: that link passes nowhere near it
    for robot in (ROBOT, np.array([1.904, 3.759, H])):     # the second once met a phantom body on link 4
        scene = body_on_link(0, 0.73, robot)
        assert link_response(np.array([6e9]), ANCHORS[0], robot, scene) is not None
        for k in range(1, 5):
            assert link_response(np.array([6e9]), ANCHORS[k], robot, scene) is None, k


def test_each_specular_path_meets_the_scene_along_its_own_legs(rig):
    # a body 0.8 m from the robot on the link to anchor 0: the direct path, the floor
    # bounce next to the robot and the echoes off the walls beside the anchor cross it;
    # the bounces off the far walls reach the robot from elsewhere and do not
    pulses, codes, _ = rig
    scene = body_on_link(0)
    link = build_link(np.random.default_rng(1), ANCHORS[0], ROBOT, pulses[0], codes[0], CFG, ROOM,
                      obstruction=lambda lines: [path_response(np.array([6e9]), pts, scene) for pts in lines])
    hit = {p.kind: p.response is not None for p in link.paths}
    assert hit["direct"] and hit["reflection:z0"]
    assert hit["reflection:x0"] and hit["reflection:y0"] and hit["reflection:z1"]
    assert not hit["reflection:x1"] and not hit["reflection:y1"]
    shadow = {p.kind: abs(p.response[0]) for p in link.paths if p.response is not None}
    assert shadow["direct"] < 0.3 and shadow["reflection:z0"] < 0.3


def test_a_body_on_one_of_five_links_does_not_pull_the_fix(rig):
    res = epoch(rig, body_on_link(0), 5)
    assert res.fix is not None
    assert np.linalg.norm(res.fix.position_m - ROBOT) < 0.005
    assert not res.used[0] and res.used[1:].all()
    assert res.features[0].human or res.features[0].excess_att_db > 6.0
    assert all(not f.human for f in res.features[1:])


@pytest.mark.parametrize("robot, k, p0, p1", [
    ((2.105, 3.141), 3, (2.556, 2.823), (2.418, 4.015)),
    ((3.035, 4.942), 0, (1.926, 4.204), (3.101, 3.960)),
    ((3.859, 3.983), 1, (3.818, 2.803), (4.978, 3.110)),
])
def test_a_wall_on_one_of_four_links_is_the_link_left_out(rig, robot, k, p0, p1):
    # a 25 cm brick wall 0.4-0.9 m in front of the robot on one of four links (geometries of
    # bench/detection.py that went wrong): the wall delays its link by 0.27 m but attenuates
    # it by only ~5 dB here, under the 6 dB at which a link is left out.  The reference fixes
    # of the other links then hold the wall's delay, and a clear link read late and "human"
    # against them; it was dropped, the wall kept and the fix came out 0.25-0.35 m off
    pulses, codes, ctx = rig
    robot = np.array([*robot, H])
    scene = Scene(slabs=(Slab(material="brick", p0=p0, p1=p1, thickness=0.25, height=2.8),))
    for seed in range(3):
        rng = np.random.default_rng([seed, k])
        frames, _ = simulate_epoch(rng, robot, ANCHORS[:4], pulses[:4], codes[:4], CFG, ROOM, scene,
                                   Clock(4e-9, 0.0), snr_db=10.0, diffuse_seed=seed)
        res = process_epoch(frames, ctx[:4], GEO4, get_estimator("dt_leading_edge"), CFG, DETECTOR)
        assert np.linalg.norm(res.fix.position_m - robot) < 0.01, seed
        assert not res.used[k] and res.used.sum() == 3
        assert not any(f.human for f in res.features), seed
        assert 0.2 < res.features[k].excess_delay_m < 0.35


class _Late:
    """The real estimator, with one link's first arrival missed by ``late_m`` (of ``n`` links)."""

    name = "late"

    def __init__(self, k, late_m, n=5):
        self.inner, self.k, self.late, self.n = get_estimator("dt_leading_edge"), k, late_m, n
        self.calls = 0

    def estimate(self, frame, ctx, response=None):
        e = self.inner.estimate(frame, ctx, response=response)
        shift = self.late / C_M_S if self.calls % self.n == self.k else 0.0
        self.calls += 1
        return ToaEstimate(e.toa_s + shift, e.coarse_s, e.peak, e.snr_db)


def test_a_wild_link_that_leaves_the_closed_form_without_a_root_is_dropped(rig):
    res_clear = epoch(rig, Scene(), 6)
    rho = res_clear.toa_s * C_M_S
    rho_bad = rho.copy()
    rho_bad[0] += 4.8
    with pytest.raises(GeometryError):            # the situation this test is about
        locate(ANCHORS, rho_bad, known_height_m=H, bounds=(ROOM.lo, ROOM.hi), sigma_m=0.003)
    res = epoch(rig, Scene(), 6, _Late(0, 4.8))
    assert res.fix is not None and not res.used[0]
    assert np.linalg.norm(res.fix.position_m - ROBOT) < 0.005


def _emulator(seed):
    from common.edge.scenario import default_scenario
    sc = default_scenario()
    r = sc.robots[0]
    emu = sc.emulator(r, np.random.default_rng(seed), DETECTOR)
    return sc, emu


def _views(sc):
    from common.emulation.robot_model import AnchorView, CoefficientPulse
    ps = load_pulse_set(4)
    return [AnchorView(a.id, sc.anchor_enu(a), sc.anchor_enu(a),
                       CoefficientPulse(ps.coefficients[a.pulse], ps.basis.order, ps.basis.knot_s), 1000 + a.pulse)
            for a in sc.anchors]


def test_a_capture_prepared_ahead_is_the_capture_the_epoch_would_take():
    sc, a = _emulator(9)
    _, b = _emulator(9)
    views = _views(sc)
    for k in range(3):                      # acquisition, then tracking
        a.epoch(0.1 * k, views, False)
        b.epoch(0.1 * k, views, False)
    a.prepare(0.3, views, False)
    ra, rb = a.epoch(0.3, views, False).result, b.epoch(0.3, views, False).result
    assert np.array_equal(ra.toa_s, rb.toa_s) and np.array_equal(ra.fix.position_m, rb.fix.position_m)
    # a capture prepared for other anchors is not used: the epoch synthesizes its own
    a.prepare(0.4, views[:3], False)
    ra = a.epoch(0.4, views, False).result
    assert ra.toa_s.size == 4 and ra.fix is not None


@pytest.mark.parametrize("grid", ["passband", "baseband"])
def test_scene_responses_interpolated_on_the_synthesis_grid_match_the_exact_ones(grid):
    from common.emulation.frontend import interpolated_responses
    from common.propagation.scene import path_crossings
    scene = Scene(slabs=(Slab(material="brick", p0=(2.3, 3.0), p1=(2.3, 4.4), thickness=0.25),),
                  bodies=body_on_link(0).bodies)
    # the passband synthesis grid, or the baseband one (all band: the last coarse point
    # lies past its end)
    f = np.fft.rfftfreq(8192, 1 / 40e9) if grid == "passband" else np.sort(6.85e9 + np.fft.fftfreq(2100, 1 / 10e9))
    for pts in ((ANCHORS[0], ROBOT), (ANCHORS[0], np.array([1.9, 3.5, 0.0]), ROBOT)):
        exact = path_response(f, pts, scene)
        assert exact is not None
        approx = interpolated_responses(f, [path_crossings(pts, scene)])[0]
        band = (f >= 3.1e9) & (f <= 10.6e9)
        err = np.abs(approx[band] - exact[band]) / np.abs(exact[band]).max()
        assert err.max() < 5e-3


@pytest.mark.parametrize("late_m", [1.0, 2.0, 4.0, 9.0])
def test_a_wild_link_of_four_is_found_by_its_signal_not_by_its_lateness(rig, late_m):
    # four links, one ToA metres late (a body hid its direct path and the receiver locked
    # on a later ray): with one link to spare every three-link subset fits exactly, and
    # which left-out link reads latest follows from the geometry, not from the error
    # (taking the latest put the fix 3.2 m off for link 0 at 2 m).  The wild link is the
    # one whose first arrival is weak against the fix of the others.
    pulses, codes, ctx = rig
    for seed in (6, 7):
        rng = np.random.default_rng(seed)
        frames, _ = simulate_epoch(rng, ROBOT, ANCHORS[:4], pulses[:4], codes[:4], CFG, ROOM, Scene(),
                                   Clock(4e-9, 0.0), snr_db=20.0, diffuse_seed=seed)
        for k in range(4):
            res = process_epoch(frames, ctx[:4], GEO4, _Late(k, late_m, 4), CFG, DETECTOR)
            assert np.linalg.norm(res.fix.position_m - ROBOT) < 0.005, (seed, k)
            assert not res.used[k] and res.used.sum() == 3


def test_a_body_that_sends_the_toa_metres_late_does_not_move_the_fix(rig):
    # a standing body 0.3 m behind a door, 1 m from the robot on the link to anchor 3
    # (a bench/detection.py trial): the direct path is 19 dB down, and the receiver's first
    # arrival is a ray 9.3 m later.  The fix of all four links still has a root; the
    # links read against it made a clear link the most attenuated, and the fix came out
    # 4.9 m off with the body's link kept in it.
    pulses, codes, ctx = rig
    robot = np.array([3.675, 4.051, H])
    scene = Scene(slabs=(Slab(kind="door", material="wood", p0=(4.569, 4.221), p1=(4.143, 5.013),
                              thickness=0.045, height=2.1),),
                  bodies=(Body(id="v", position=(4.556, 4.846), posture="standing", heading_deg=116.0),))
    # two diffuse realizations that put link 3's first arrival metres late (4.1 and 3.4 m; about
    # one realization in eighty of this geometry does: diffuse seeds 12000-12799 hold ten, and
    # every one of the ten keeps its fix within 0.5 mm), each with three noise draws
    for diffuse_seed, seed in [(d, s) for d in (12100, 12170) for s in range(3)]:
        frames, _ = simulate_epoch(np.random.default_rng(seed), robot, ANCHORS[:4], pulses[:4], codes[:4], CFG,
                                   ROOM, scene, Clock(4e-9, 0.0), snr_db=30.0, diffuse_seed=diffuse_seed)
        res = process_epoch(frames, ctx[:4], GEO4, get_estimator("dt_leading_edge"), CFG, DETECTOR)
        # the situation this test is about (a change of the diffuse draw moves it: find the
        # realizations again, as above)
        assert res.toa_s[3] * C_M_S - res.toa_s[0] * C_M_S > 3.0
        assert np.linalg.norm(res.fix.position_m - robot) < 0.005
        assert not res.used[3] and res.features[3].human
        assert not any(f.human for f in res.features[:3])


def _echo_locked(rig, robot, k, late_m, seed=6):
    """Four links at 20 dB; link ``k`` carries a strong echo ``late_m`` after its direct
    path, and its ToA is taken on the echo (a receiver that locked on a strong later
    ray: what a body hiding the direct path does).  Against the fix of the others the
    link then reads clear, not weak."""
    pulses, codes, ctx = rig
    rng = np.random.default_rng(seed)
    frames, _ = simulate_epoch(rng, robot, ANCHORS[:4], pulses[:4], codes[:4], CFG, ROOM, Scene(),
                               Clock(4e-9, 0.0), snr_db=20.0, diffuse_seed=seed)
    n = int(round(late_m / C_M_S * CFG.fs_hz))
    frames = [f + 0.9 * np.roll(f, n) if i == k else f for i, f in enumerate(frames)]
    return frames, ctx[:4], _Late(k, n / CFG.fs_hz * C_M_S, 4)


@pytest.mark.parametrize("robot", [ROBOT, np.array([3.4, 2.2, H])])
def test_a_prior_from_the_last_fix_picks_the_right_link_to_leave_out(rig, robot):
    # a link whose ToA locks on a strong ray 1.2-2.3 m late reads clear against the fix
    # of the others: another link goes out in its place and the exact three-link fix
    # lands metres away (8 of these 16 cases without a prior).  Where the robot can be
    # (its last fix, 0.3 m) picks the hypothesis: every fix within 5 mm, the wild link out
    off = []
    for k in range(4):
        for late in (1.2, 2.3):
            frames, ctx, est = _echo_locked(rig, robot, k, late)
            plain = process_epoch(frames, ctx, GEO4, est, CFG, DETECTOR)
            off.append(float(np.linalg.norm(plain.fix.position_m - robot)))
            frames, ctx, est = _echo_locked(rig, robot, k, late)
            res = process_epoch(frames, ctx, GEO4, est, CFG, DETECTOR, prior=(robot + np.array([0.04, -0.03, 0.0]), 0.3))
            assert np.linalg.norm(res.fix.position_m - robot) < 0.005, (k, late)
            assert not res.used[k] and res.used.sum() == 3, (k, late)
    assert max(off) > 1.0                # the situation this test is about


def test_a_wrong_prior_does_not_move_a_clean_fix(rig):
    # the prior only chooses among hypotheses when links were left out: with every link
    # consistent, a prior 2 m away (the robot was carried, its last fix is stale) changes nothing
    pulses, codes, ctx = rig
    rng = np.random.default_rng(3)
    frames, _ = simulate_epoch(rng, ROBOT, ANCHORS[:4], pulses[:4], codes[:4], CFG, ROOM, Scene(),
                               Clock(4e-9, 0.0), snr_db=20.0, diffuse_seed=3)
    est = get_estimator("dt_leading_edge")
    plain = process_epoch(frames, ctx[:4], GEO4, est, CFG, DETECTOR)
    res = process_epoch(frames, ctx[:4], GEO4, est, CFG, DETECTOR, prior=(ROBOT + np.array([2.0, 0.0, 0.0]), 0.3))
    assert res.used.all() and np.array_equal(res.fix.position_m, plain.fix.position_m)
    assert np.linalg.norm(res.fix.position_m - ROBOT) < 0.005
    # and with a wild link and a wrong prior, no hypothesis is inside it: the plain answer stands
    frames, ctx4, est = _echo_locked(rig, ROBOT, 0, 2.3)
    plain = process_epoch(frames, ctx4, GEO4, est, CFG, DETECTOR)
    frames, ctx4, est = _echo_locked(rig, ROBOT, 0, 2.3)
    res = process_epoch(frames, ctx4, GEO4, est, CFG, DETECTOR, prior=(ROBOT + np.array([0.0, 2.5, 0.0]), 0.3))
    assert np.array_equal(res.used, plain.used)
    assert np.allclose(res.fix.position_m, plain.fix.position_m, atol=1e-6)
    for bad in ((ROBOT[:2], 0.3), (ROBOT, 0.0), (ROBOT * np.nan, 0.3)):
        with pytest.raises(ValueError, match="prior"):
            process_epoch(frames, ctx4, GEO4, est, CFG, DETECTOR, prior=bad)


def test_the_emulated_robot_takes_its_prior_from_its_last_good_fix():
    sc, emu = _emulator(9)
    views = _views(sc)
    assert emu.prior(0.0) is None                     # no fix yet
    for k in range(3):
        out = emu.epoch(0.1 * k, views, False)
    centre, radius = emu.prior(0.3)
    assert np.array_equal(centre, out.result.fix.position_m)
    assert radius == pytest.approx(emu.params.prior_base_m + 2 * sc.robots[0].speed_m_s * 0.1)
    assert np.linalg.norm(centre - emu.true_position(0.3)) < radius
    assert emu.prior(0.2 + emu.params.prior_max_age_s + 0.01) is None      # too old to bound anything


def test_acquisition_stops_when_the_epoch_is_out_of_time():
    # a cold robot whose clock is 200 ns off finds no fix in its first capture window
    # and searches shifted windows; the real-time robot lets an epoch search only
    # until its work deadline
    from common.edge.scenario import default_scenario
    sc = default_scenario()
    views = _views(sc)
    robot = sc.robots[0].model_copy(update={"clock_offset_s": 200e-9})
    asked = []
    free = sc.emulator(robot, np.random.default_rng(1), DETECTOR)
    out = free.epoch(0.0, views, False, out_of_time=lambda: asked.append(1) and False)
    assert free._good(out.result) and free.budget_stops == 0 and len(asked) >= 1   # it had to search
    cut = sc.emulator(robot, np.random.default_rng(1), DETECTOR)
    out = cut.epoch(0.0, views, False, out_of_time=lambda: True)
    assert not cut._good(out.result)
    assert cut.budget_stops == 1 and cut.misses == 1


def test_a_robot_left_in_a_wrong_state_finds_its_fix_again_within_two_seconds():
    # whatever a bad stretch left (a clock estimate 27 ns off tracked with a wrong rate,
    # a prior 2 m away), the robot acquires afresh: good fixes again within 2 s
    from common.edge.scenario import default_scenario
    sc = default_scenario()
    views = _views(sc)
    emu = sc.emulator(sc.robots[0], np.random.default_rng(4), DETECTOR)
    for k in range(10):
        emu.epoch(k / 10, views, False)
    assert emu.last_good_t is not None
    t0 = 1.0
    emu.bias_hist = [(0.8, emu.bias_hist[-1][1] + 27e-9), (0.9, emu.bias_hist[-1][1] + 29e-9)]
    emu.last_fix = (0.9, emu.last_fix[1] + np.array([2.0, 0.0, 0.0]))
    recovered = _seconds_to_a_good_fix(emu, views, t0, 40)
    assert recovered is not None and recovered <= 2.0, recovered


def test_the_clock_line_through_the_fixes_is_robust_to_one_wrong_bias():
    from common.estimation.tracking import clock_line
    ts = np.arange(10) * 0.1
    bs = 5e-9 + 56e-9 * ts
    assert clock_line(list(zip(ts, bs)), 1.5) == pytest.approx(5e-9 + 56e-9 * 1.5, abs=1e-15)
    assert clock_line([(0.3, 7e-9)], 9.0) == 7e-9
    wrong = bs.copy()
    wrong[-2] -= 2.5e-9                     # a fix that left out the wrong link: 0.75 m of bias off
    assert clock_line(list(zip(ts, wrong)), 1.5) == pytest.approx(5e-9 + 56e-9 * 1.5, abs=1e-14)
    # the line through the last two points would take its rate from it: 25 ns off in 1 s
    last_two = wrong[-1] + (wrong[-1] - wrong[-2]) / 0.1 * (1.5 - ts[-1])
    assert abs(last_two - (5e-9 + 56e-9 * 1.5)) > 10e-9
    with pytest.raises(ValueError):
        clock_line([], 0.0)


def _drifting_robot(seed: int):
    from common.edge.scenario import default_scenario
    sc = default_scenario()
    emu = sc.emulator(sc.robots[0], np.random.default_rng(seed), DETECTOR)
    emu.clock = (4e-9, 5.6e-8)               # 56 ns a second: 0.8 symbol periods of 70 ns a second
    return emu, _views(sc)


def _bias_error_s(emu, t):
    return emu.clock[0] + emu.clock[1] * t - emu.bias_estimate(t)


def _right(out) -> bool:
    """The epoch's fix fits its links and lies within 5 cm of the truth."""
    from common.estimation.fixing import rms_residual
    fix = out.result.fix
    return fix is not None and rms_residual(fix) < 0.05 and np.linalg.norm(fix.position_m - out.truth_m) < 0.05


def _seconds_to_a_good_fix(emu, views, t0: float, epochs: int):
    """Seconds from ``t0`` to the first right fix, epochs 0.1 s apart (None: none within)."""
    for k in range(epochs):
        if _right(emu.epoch(t0 + k / 10, views, False)):
            return k / 10
    return None


def test_one_wrong_bias_in_the_clock_tracking_does_not_lose_the_capture():
    emu, views = _drifting_robot(5)
    for k in range(30):
        emu.epoch(k / 10, views, False)
    assert len(emu.bias_hist) >= 5 and abs(_bias_error_s(emu, 3.0)) < 0.05e-9
    t_last, b_last = emu.bias_hist[-1]
    emu.bias_hist[-1] = (t_last, b_last - 2.5e-9)       # a fix that fed the clock 0.75 m off
    good = sum(_right(emu.epoch(k / 10, views, False)) for k in range(30, 60))
    assert good >= 28 and emu.resets == 0
    assert abs(_bias_error_s(emu, 6.0)) < 0.2e-9


def test_after_a_long_gap_the_robot_reacquires_where_its_drifting_clock_has_gone():
    # three seconds of tracking, then 17 s without an epoch (a robot that stopped listening):
    # its clock has drifted by a microsecond, fifteen symbol periods, far outside the
    # acquisition's search around zero; the reset keeps the capture where the clock is expected
    emu, views = _drifting_robot(6)
    for k in range(30):
        emu.epoch(k / 10, views, False)
    t0 = 20.0
    assert emu.clock[0] + emu.clock[1] * t0 > 1.0e-6
    recovered = _seconds_to_a_good_fix(emu, views, t0, 30)
    assert emu.resets == 1
    assert recovered is not None and recovered <= 2.0, recovered


def test_fixes_with_no_link_to_spare_keep_the_capture_on_a_drifting_clock():
    # three anchors for a fix at known height: no fix has a link to spare, so none feeds the
    # clock tracking; the capture window follows the good fixes all the same, or a clock
    # drifting 56 ns a second leaves it a symbol period (70 ns) behind within 1.3 s
    emu, views = _drifting_robot(7)
    good = [_right(emu.epoch(k / 10, views[:3], False)) for k in range(60)]
    assert not emu.bias_hist                          # the tracking was never fed
    assert sum(good[20:]) >= 38 and abs(_bias_error_s(emu, 6.0)) < 2e-9


def _tracked_then_a_period_off(seed: int, params=None):
    """A robot tracked for 2 s on a still clock, then its clock tracking moved one symbol
    period late (what a wrong unwrapping leaves: ranges modulo the period cannot tell)."""
    from dataclasses import replace
    emu, views = _drifting_robot(seed)
    emu.clock = (4e-9, 0.0)
    if params is not None:
        emu.params = replace(emu.params, **params)
    for k in range(20):
        emu.epoch(k / 10, views, False)
    period = emu.cfg.symbol_period_s
    emu.bias_hist = [(t, b + period) for t, b in emu.bias_hist]
    emu.window_hist = [(t, b + period) for t, b in emu.window_hist]
    return emu, views


def test_the_training_code_reads_a_capture_opened_a_symbol_late():
    # each link's training code reads how many symbol periods late its capture was opened.
    # A link whose ToA lands on another ray can misread it, and the robot takes the majority:
    # over seeds 0-39, 16 of 320 link reads were wrong (10 of 320 with the 802.15.4a rays
    # drawn link by link); four links that split two against two read no slip (seed 3)
    from common.estimation.toa import code_slip, code_slip_residuals
    reads = wrong = majority_wrong = 0
    for seed in range(8):
        emu, views = _tracked_then_a_period_off(seed)
        _, ctxs = emu._contexts(views, False)
        period = emu.cfg.symbol_period_s
        for late in (0, 1, 2) if seed == 5 else (0, 1):
            b_hat = emu.bias_estimate(2.0) - period + late * period
            frames = emu._capture(2.0, views, False, b_hat)
            res = emu._estimate(frames, views, False, b_hat, 2.0)
            if late == 2:
                # two periods late some ToAs land on a later ray: the majority reads it
                assert emu.slip_of(res) == late, (late, res.slips)
                continue
            majority_wrong += emu.slip_of(res) != late
            for fr, ctx, toa, slip in zip(frames, ctxs, res.toa_s, res.slips):
                reads += 1
                if slip != late:
                    wrong += 1
                    continue
                r = code_slip_residuals(fr, ctx, float(toa))
                assert r[late] < 0.02 and min(np.delete(r, late)) > 0.04, (seed, late, r)
                assert code_slip(fr, ctx, float(toa), 6.0) == late
    assert wrong <= 0.1 * reads and majority_wrong <= 1, (wrong, reads, majority_wrong)
    # noise alone fits no shift better than another
    noise = np.array([1, 1j]) @ np.random.default_rng(3).standard_normal((2, frames[0].size))
    assert code_slip(noise, ctxs[0], float(res.toa_s[0]), 6.0) == 0


def test_a_capture_a_symbol_late_is_opened_again_on_the_right_period():
    # the tracking a whole period late: every link's range fits modulo the period, but its
    # despreading pairs each block with the next training symbol and reads it attenuated
    emu, views = _tracked_then_a_period_off(5)
    outs = [emu.epoch(2.0 + k / 10, views, False) for k in range(10)]
    assert emu.realigned == 1 and emu.resets == 0
    assert all(_right(o) for o in outs)
    assert all(f is not None and not f.human for o in outs for f in o.result.features)
    assert abs(_bias_error_s(emu, 3.0)) < 0.2e-9
    # without the check (a margin no residual can meet) the same capture reads bodies
    emu, views = _tracked_then_a_period_off(5, {"slip_margin_db": 1000.0})
    outs = [emu.epoch(2.0 + k / 10, views, False) for k in range(10)]
    assert emu.realigned == 0
    assert abs(_bias_error_s(emu, 3.0)) > 50e-9
