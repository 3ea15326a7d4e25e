"""Positioning: Bancroft known answers, the known-height solution, GN, GDOP and PEB."""

import itertools

import numpy as np
import pytest

from common.estimation.bounds import peb_m
from common.estimation.position import (GeometryError, bancroft, bancroft_roots, gauss_newton, gdop, locate,
                             solve_known_height)

ATOL_M = 1e-6          # one micrometre
ROOM = (np.zeros(3), np.array([6.0, 6.0, 3.0]))
CORNERS = np.array([[0.1, 0.1, 2.9], [5.9, 0.1, 2.9], [0.1, 5.9, 2.9], [5.9, 5.9, 2.9]])

# Borre's bancroft.m test vector ([Borre], docs/references.md): rows [x, y, z, pseudo-range] (m)
BORRE = np.array([
    [-11716227.778, -10118754.628, 21741083.973, 22163882.029],
    [-12082643.974, -20428242.179, 11741374.154, 21492579.823],
    [14373286.650, -10448439.349, 19596404.858, 21492492.771],
    [10278432.244, -21116508.618, -12689101.970, 25284588.982]])
BORRE_SOLUTION = np.array([595025.053, -4856501.221, 4078329.981])


def pseudo_ranges(anchors, p, b):
    return np.linalg.norm(anchors - p, axis=1) + b


def test_borre_public_vector():
    roots = bancroft_roots(BORRE[:, :3], BORRE[:, 3])
    # the root on the Earth's surface; the published figure includes Earth rotation,
    # which moves it by well under a metre here
    near = min(roots, key=lambda r: abs(np.linalg.norm(r[0]) - 6.37e6))
    assert np.linalg.norm(near[0] - BORRE_SOLUTION) < 0.01


def test_bancroft_recovers_random_geometries_and_is_order_invariant():
    rng = np.random.default_rng(123)
    for _ in range(50):
        n = rng.integers(4, 9)
        anchors = rng.uniform(-20, 20, (n, 3))
        p = rng.uniform(-5, 5, 3)
        b = rng.uniform(-30, 30)
        rho = pseudo_ranges(anchors, p, b)
        est_p, est_b = min(bancroft_roots(anchors, rho), key=lambda r: np.linalg.norm(r[0] - p))
        np.testing.assert_allclose(est_p, p, atol=ATOL_M)
        assert est_b == pytest.approx(b, abs=ATOL_M)
        perm = rng.permutation(n)
        q_p, q_b = min(bancroft_roots(anchors[perm], rho[perm]), key=lambda r: np.linalg.norm(r[0] - p))
        np.testing.assert_allclose(q_p, est_p, atol=ATOL_M)


def test_bancroft_root_selection_by_bounds():
    anchors = np.array([[0.1, 0.1, 2.9], [5.9, 0.1, 2.5], [0.1, 5.9, 2.7], [5.9, 5.9, 2.9]])
    p, b = np.array([2.0, 4.0, 0.3]), 5.0
    est, eb = bancroft(anchors, pseudo_ranges(anchors, p, b), ROOM)
    np.testing.assert_allclose(est, p, atol=ATOL_M)
    with pytest.raises(GeometryError, match="no physically valid root"):
        bancroft(anchors, pseudo_ranges(anchors, np.array([50.0, 50, 50]), b), ROOM, margin_m=0.1)


def test_known_height_with_three_and_four_coplanar_anchors():
    rng = np.random.default_rng(5)
    for n in (3, 4):
        for _ in range(20):
            p = np.r_[rng.uniform(0.3, 5.7, 2), 0.1]
            b = rng.uniform(-3, 3)
            a = CORNERS[:n]
            est, eb = solve_known_height(a, pseudo_ranges(a, p, b), 0.1, ROOM)
            np.testing.assert_allclose(est, p, atol=ATOL_M)
            assert eb == pytest.approx(b, abs=ATOL_M)


def test_locate_all_anchor_orders_agree():
    p, b = np.array([1.7, 4.2, 0.1]), 0.77
    rho = pseudo_ranges(CORNERS, p, b) + np.array([1e-3, -2e-3, 0.5e-3, 1e-3])
    ref = locate(CORNERS, rho, known_height_m=0.1, bounds=ROOM).position_m
    for perm in itertools.permutations(range(4)):
        perm = list(perm)
        est = locate(CORNERS[perm], rho[perm], known_height_m=0.1, bounds=ROOM).position_m
        np.testing.assert_allclose(est, ref, atol=1e-9)


def test_gauss_newton_covariance_matches_monte_carlo():
    anchors = np.vstack([CORNERS, [[3.0, 0.1, 2.9], [3.0, 5.9, 2.9]]])
    p, b, sigma = np.array([2.0, 3.5, 0.1]), 1.0, 0.01
    rng = np.random.default_rng(77)
    ests, covs = [], []
    for _ in range(400):
        rho = pseudo_ranges(anchors, p, b) + rng.normal(0, sigma, anchors.shape[0])
        fix = locate(anchors, rho, known_height_m=0.1, sigma_m=sigma, bounds=ROOM)
        ests.append(fix.position_m[:2])
        covs.append(fix.cov_m2[:2, :2])
    emp = np.cov(np.array(ests).T)
    pred = np.mean(covs, axis=0)
    # variance estimates from 400 draws: relative standard error ~7 %
    np.testing.assert_allclose(np.diag(emp), np.diag(pred), rtol=0.25)


def test_degenerate_inputs_raise_clear_errors():
    p, b = np.array([1.0, 2.0, 0.1]), 0.0
    with pytest.raises(GeometryError, match="at least 4"):
        bancroft(CORNERS[:3], pseudo_ranges(CORNERS[:3], p, b))
    with pytest.raises(GeometryError, match="at least 3"):
        solve_known_height(CORNERS[:2], pseudo_ranges(CORNERS[:2], p, b), 0.1)
    collinear = np.array([[0.0, 0, 3], [1.0, 0, 3], [2.0, 0, 3], [3.0, 0, 3]])
    with pytest.raises(GeometryError):
        bancroft(collinear, pseudo_ranges(collinear, p, b))
    with pytest.raises(GeometryError):
        gauss_newton(collinear, pseudo_ranges(collinear, p, b), p + 0.1, b)
    with pytest.raises(GeometryError, match="finite"):
        bancroft(CORNERS, np.array([1.0, np.nan, 2.0, 3.0]))
    with pytest.raises(GeometryError, match="one pseudo-range per anchor"):
        bancroft(CORNERS, np.ones(3))


def test_gdop_and_peb():
    p = np.array([3.0, 3.0, 0.1])
    g_floor = gdop(CORNERS, p, known_height=True)
    # symmetric geometry: independent closed form of sqrt(trace((H^T H)^-1))
    u = (p - CORNERS) / np.linalg.norm(p - CORNERS, axis=1)[:, None]
    H = np.column_stack([u[:, :2], np.ones(4)])
    assert g_floor == pytest.approx(np.sqrt(np.trace(np.linalg.inv(H.T @ H))))
    # coplanar anchors with unknown height and bias: far worse than with the floor constraint
    assert gdop(CORNERS, p + [0.4, 0.3, 0]) > 10 * gdop(CORNERS, p + [0.4, 0.3, 0], known_height=True)
    # PEB scales as 1/sqrt(SNR)
    a = peb_m(CORNERS, p + [0.5, 0.2, 0], 5e9, 1000.0, known_height=True)
    assert peb_m(CORNERS, p + [0.5, 0.2, 0], 5e9, 4000.0, known_height=True) == pytest.approx(a / 2)
    with pytest.raises(GeometryError):
        peb_m(np.array([[0.0, 0, 3], [1.0, 0, 3], [2.0, 0, 3]]), np.array([5.0, 0, 3]), 5e9, 100.0)


def test_batched_leave_one_out_fixes_equal_one_by_one():
    # the detector's leave-one-out references are batched; each must be the fix that
    # gauss_newton gives on its own links, and fail where it fails
    from common.estimation.position import GeometryError, gauss_newton, gauss_newton_many
    rng = np.random.default_rng(42)
    for trial in range(60):
        n = int(rng.integers(4, 17))
        known = bool(trial % 2)
        anchors = np.c_[rng.uniform(0, 6, (n, 2)), rng.uniform(0.3, 2.9, n)]
        robot = np.r_[rng.uniform(0.5, 5.5, 2), 0.1]
        rho = np.linalg.norm(anchors - robot, axis=1) + 1.3 + rng.normal(0, 0.003, n)
        rho[rng.integers(n)] += rng.uniform(0, 0.4)            # a wall's late link
        masks = ~np.eye(n, dtype=bool)
        p0 = robot + np.r_[rng.normal(0, 0.05, 2), 0.0 if known else 0.05]
        pos, bias, ok = gauss_newton_many(anchors, rho, masks, p0, 1.3, 0.003, known_height=known, tol_m=1e-6)
        for i in range(n):
            try:
                f = gauss_newton(anchors[masks[i]], rho[masks[i]], p0, 1.3, 0.003, known_height=known, tol_m=1e-6)
            except GeometryError:
                assert not ok[i]
                continue
            assert ok[i]
            assert np.abs(f.position_m - pos[i]).max() < 1e-7 and abs(f.bias_m - bias[i]) < 1e-7



def test_batched_subset_fixes_equal_locate_one_by_one():
    # the subset searches (one link out, several out) solve their subsets at once; each must
    # be what locate gives on its own links (closed form, Gauss-Newton, covariance,
    # residuals), and None where locate raises
    from itertools import combinations
    from common.estimation.position import GeometryError, locate, locate_many
    rng = np.random.default_rng(43)
    failures, total = 0, 0
    for trial in range(40):
        n = int(rng.integers(4, 9))
        known = 0.1 if trial % 2 else None
        anchors = np.c_[rng.uniform(0, 12, (n, 2)), rng.uniform(0.2, 2.9, n)]
        robot = np.r_[rng.uniform(1, 11, 2), 0.1]
        rho = np.linalg.norm(anchors - robot, axis=1) + 1.3 + rng.normal(0, 0.01, n)
        rho[rng.choice(n, 2, replace=False)] += rng.uniform(0.3, 4.0, 2)         # two blocked links
        bounds = (np.zeros(3), np.array([12.0, 12.0, 3.0]))
        masks = np.array([[i not in out for i in range(n)] for k in (1, 2) for out in combinations(range(n), k)])
        many = locate_many(anchors, rho, masks, known_height_m=known, sigma_m=0.01, bounds=bounds)
        total += len(masks)
        for mk, got in zip(masks, many):
            try:
                one = locate(anchors[mk], rho[mk], known_height_m=known, sigma_m=0.01, bounds=bounds)
            except GeometryError:
                assert got is None
                failures += 1
                continue
            assert got is not None and got.method == one.method
            # to rounding (a fix hundreds of metres off, where ten iterations do not converge,
            # to 1e-8 of its distance)
            assert np.allclose(got.position_m, one.position_m, rtol=1e-8, atol=1e-7)
            assert np.isclose(got.bias_m, one.bias_m, rtol=1e-8, atol=1e-7)
            assert np.allclose(got.residuals_m, one.residuals_m, rtol=1e-8, atol=1e-7)
            assert np.allclose(got.cov_m2, one.cov_m2, rtol=1e-6, atol=1e-12)
    assert total - failures > 200            # subsets with a fix to compare (too few links: none)

def test_subset_closed_forms_at_once_fail_where_one_by_one_fails():
    # the subset searches solve every subset's closed form in one stack: a degenerate subset
    # (anchors in a row, in 3D), one with no root in the site, one holding a link without a range
    # and one with too few links must each come out None, and the others as locate gives them
    from common.estimation.position import locate_many
    rng = np.random.default_rng(8)
    anchors = np.array([[0.0, 0, 3], [1.0, 0, 3], [2.0, 0, 2.8], [3.0, 0, 2.9],     # a row along y = 0
                        [6.0, 6, 2.9], [0.0, 6, 2.5], [6.0, 0.5, 2.2]])
    robot = np.array([2.5, 3.0, 0.1])
    rho = pseudo_ranges(anchors, robot, 0.7) + rng.normal(0, 0.002, len(anchors))
    rho_bad = rho.copy()
    rho_bad[6] = np.nan
    masks = np.array([[1, 1, 1, 1, 0, 0, 0],       # in a row: degenerate in 3D (y unknown)
                      [1, 1, 0, 0, 0, 0, 0],       # too few links
                      [0, 0, 1, 1, 1, 1, 1],       # holds the link without a range
                      [1, 0, 1, 0, 1, 1, 0],
                      [0, 1, 1, 1, 1, 1, 0],
                      [1, 1, 1, 1, 1, 1, 0]], bool)
    for known in (0.1, None):
        many = locate_many(anchors, rho_bad, masks, known_height_m=known, sigma_m=0.01, bounds=ROOM)
        for mk, got in zip(masks, many):
            try:
                one = locate(anchors[mk], rho_bad[mk], known_height_m=known, sigma_m=0.01, bounds=ROOM)
            except GeometryError:
                assert got is None
                continue
            assert got is not None
            assert np.allclose(got.position_m, one.position_m, atol=1e-9) and np.isclose(got.bias_m, one.bias_m)
        assert many[1] is None and many[2] is None
        # on the floor the row still fixes the robot, on the side of it the site holds
        assert (many[0] is None) == (known is None)
        # (in 3D the anchors' heights, 2.2-3 m, leave the robot's own height poorly determined)
        assert all(f is not None and np.linalg.norm(f.position_m - robot) < (0.05 if known else 0.25)
                   for f in many[3:])
    # a range set with no root in the site: every subset out, as one by one
    far = pseudo_ranges(anchors, np.array([40.0, 40.0, 0.1]), 0.7)
    assert locate_many(anchors, far, masks[3:], known_height_m=0.1, bounds=ROOM) == [None] * 3
    with pytest.raises(GeometryError, match="no physically valid"):
        solve_known_height(anchors[masks[3]], far[masks[3]], 0.1, ROOM)


def test_stacked_closed_forms_equal_the_single_solvers_to_the_last_bit():
    # the subset searches' stacked Bancroft and known-height solutions are the single
    # solvers' operations on a stack: the same roots, the same choice, the same failures
    from common.estimation.position import _closed_form_rows
    rng = np.random.default_rng(12)
    for c, known in ((3, 0.1), (4, 0.1), (6, 0.1), (4, None), (5, None), (8, None)):
        a = np.c_[rng.uniform(0, 12, (40, c, 2)), rng.uniform(0.2, 2.9, (40, c, 1))]
        a[:5, :, 2] = 2.0                                           # coplanar sets
        p = np.c_[rng.uniform(-1, 13, (40, 2)), np.full(40, 0.1) if known else rng.uniform(0, 3, 40)]
        r = np.linalg.norm(a - p[:, None, :], axis=2) + rng.uniform(-3, 3, (40, 1)) + rng.normal(0, 0.02, (40, c))
        bounds = (np.zeros(3), np.array([12.0, 12.0, 3.0]))
        pos, bias, why = _closed_form_rows(a, r, known, bounds)
        for k in range(40):
            try:
                q, b = solve_known_height(a[k], r[k], known, bounds) if known else bancroft(a[k], r[k], bounds)
            except GeometryError as e:
                assert why[k] == (1 if "degenerate" in str(e) else 2), (c, known, k, str(e))
                continue
            assert why[k] == 0
            np.testing.assert_array_equal(pos[k], q)
            assert bias[k] == b


def test_with_four_anchors_the_root_inside_the_site_wins_over_one_in_its_margin():
    # both roots of the quadratic fit four ranges exactly; the site decides
    from common.estimation.position import bancroft, bancroft_roots
    rng = np.random.default_rng(1)
    rng.uniform(0, 10, (4, 3)), rng.uniform(2, 8, 3)                # the draw before (seed 1, second draw)
    a, p = rng.uniform(0, 10, (4, 3)), rng.uniform(2, 8, 3)
    r = np.linalg.norm(a - p, axis=1) + 1.0
    other = [q for q, _ in bancroft_roots(a, r) if np.linalg.norm(q - p) > 0.5][0]
    got, _ = bancroft(a, r, bounds=(np.full(3, 2.0), np.full(3, 8.0)), margin_m=2.0)
    assert np.allclose(got, p, atol=1e-6)
    got, _ = bancroft(a, r, bounds=(np.array([0.0, 4.0, 4.0]), np.array([3.0, 8.0, 7.0])), margin_m=2.0)
    assert np.allclose(got, other, atol=1e-6)
