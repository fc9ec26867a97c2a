"""Reconstruction (eq. 5) and the precomputed subset geometry against independent derivations."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from fdir import SensorArray
from fdir.errors import ConfigurationError
from fdir.parity import count_bases, detectable_faults, isolable_faults, spans_3d
from fdir.reconstruction import (
    GeometryTable,
    estimator_matrix,
    mask_of,
    members_of,
    reconstruction_matrix,
)

ARRAY = SensorArray.preset("seed-9")
H = ARRAY.H
SIGMA = np.array([2e-3, 3e-3, 2e-3, 1e-3, 2e-3, 2.5e-3, 2e-3, 4e-3, 2e-3])


def test_estimator_is_weighted_least_squares() -> None:
    rng = np.random.default_rng(0)
    m = rng.normal(size=9)
    rows = [0, 2, 3, 5, 6, 8]
    p = estimator_matrix(H, rows, SIGMA)
    # independent: lstsq on rows scaled by 1 / sigma
    w = 1.0 / SIGMA[rows]
    expected, *_ = np.linalg.lstsq(H[rows] * w[:, None], m[rows] * w, rcond=None)
    np.testing.assert_allclose(p @ m, expected, rtol=1e-12, atol=1e-14)
    assert (p[:, [1, 4, 7]] == 0.0).all()
    with pytest.raises(ConfigurationError, match="span"):
        estimator_matrix(H, [0, 1, 6], SIGMA)  # x, x', S1 lie in one plane


def test_reconstruction_matrix_is_the_documents_c_b() -> None:
    kh = np.linspace(0.8, 1.6, 9)
    a = np.array([3.0, -2.0, 7.0])
    f = kh * (H @ a)  # noise-free raw outputs
    healthy, failed = [0, 2, 4, 6, 7, 8], [1, 3, 5]
    c = reconstruction_matrix(H, healthy, failed, kh)
    # f_F = C_B f_G exactly on noise-free outputs (tolerance zero, eq. 5)
    np.testing.assert_allclose(c @ f[healthy], f[failed], rtol=1e-12)
    # C_B = diag(Kh_F) H_F (H_G^T H_G)^-1 H_G^T diag(Kh_G)^-1, written out
    hg = H[healthy]
    expected = (
        np.diag(kh[failed])
        @ H[failed]
        @ np.linalg.inv(hg.T @ hg)
        @ hg.T
        @ np.diag(1.0 / kh[healthy])
    )
    np.testing.assert_allclose(c, expected, rtol=1e-12, atol=1e-15)
    with pytest.raises(ConfigurationError, match="also healthy"):
        reconstruction_matrix(H, [0, 1, 2, 4], [1])


def test_masks() -> None:
    assert mask_of([0, 3, 8]) == 0b100001001
    assert members_of(0b100001001, 9) == (0, 3, 8)


def test_subset_geometry_of_every_spanning_subset() -> None:
    table = GeometryTable(ARRAY, SIGMA)
    rng = np.random.default_rng(1)
    m = rng.normal(size=9)
    checked = 0
    for size in range(3, 10):
        for rows in itertools.combinations(range(9), size):
            geo = table[mask_of(rows)]
            assert geo.spans == spans_3d(H, rows)
            if not geo.spans:
                continue
            checked += 1
            r = size - 3
            assert geo.dof == r
            vs = geo.Vs
            # V_s = V_w diag(1/sigma): V_w H_w = 0 and V_w V_w^T = I on the rows in use
            vw = vs * SIGMA[None, :]
            hw = H / SIGMA[:, None]
            np.testing.assert_allclose(vw[:, list(rows)] @ hw[list(rows)], 0.0, atol=1e-9)
            np.testing.assert_allclose(vw @ vw.T, np.eye(r), atol=1e-9)
            out = [i for i in range(9) if i not in rows]
            assert (geo.stack[:, out] == 0.0).all()
            # stack = [P; H P; V_s; V_w^T V_s]
            y = geo.stack @ m
            a = estimator_matrix(H, rows, SIGMA) @ m
            np.testing.assert_allclose(y[:3], a, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(y[3:12], H @ a, rtol=1e-9, atol=1e-12)
            p = y[12 : 12 + r]
            z = y[12 + r :]
            # the whitened chi-square is the weighted residual sum of squares
            res = (m[list(rows)] - H[list(rows)] @ a) / SIGMA[list(rows)]
            assert float(p @ p) == pytest.approx(float(res @ res), rel=1e-9, abs=1e-12)
            np.testing.assert_allclose(z, vw.T @ p, atol=1e-9)
            np.testing.assert_allclose(geo.w, np.diag(vw.T @ vw), atol=1e-12)
    assert checked == sum(
        1 for s in range(3, 10) for c in itertools.combinations(range(9), s) if spans_3d(H, c)
    )


def test_single_fault_statistic_is_the_drop_of_the_chi_square_without_the_sensor() -> None:
    # T_j = z_j^2 / w_jj equals D(G) - D(G \\ j): an independent check of the GLT formula
    table = GeometryTable(ARRAY, SIGMA)
    m = H @ np.array([1.0, 2.0, 3.0]) + np.random.default_rng(2).normal(0, SIGMA)
    m[4] += 0.05
    full = table[table.full_mask]
    y = full.stack @ m
    d_full = float(y[12:18] @ y[12:18])
    z = y[18:]
    for j in range(9):
        sub = table[table.full_mask & ~(1 << j)]
        ys = sub.stack @ np.where(np.arange(9) == j, 0.0, m)
        d_sub = float(ys[12:17] @ ys[12:17])
        assert z[j] ** 2 * full.inv_w[j] == pytest.approx(d_full - d_sub, rel=1e-9, abs=1e-9)
    # and the pair statistic D_S = D(G) - D(G \\ S)
    for k, (i, j) in enumerate(zip(full.pair_i, full.pair_j, strict=True)):
        g11, g12, g22 = full.pair_g[k]
        ds = g11 * z[i] ** 2 + 2 * g12 * z[i] * z[j] + g22 * z[j] ** 2
        sub = table[table.full_mask & ~(1 << int(i)) & ~(1 << int(j))]
        keep = np.ones(9, dtype=bool)
        keep[[i, j]] = False
        ys = sub.stack @ np.where(keep, m, 0.0)
        d_sub = float(ys[12:16] @ ys[12:16])
        assert ds == pytest.approx(d_full - d_sub, rel=1e-9, abs=1e-9)


def test_counts_against_fdir_parity_on_sampled_subsets() -> None:
    table = GeometryTable(ARRAY, np.full(9, 2e-3))
    rng = np.random.default_rng(3)
    masks = {table.full_mask} | {int(x) for x in rng.integers(1, 512, size=40)}
    for mask in masks:
        rows = list(members_of(mask, 9))
        geo = table[mask]
        assert geo.bases == count_bases(H, rows)
        if geo.spans:
            assert geo.detectable == detectable_faults(H[rows])
            assert geo.isolable == isolable_faults(H[rows])
        else:
            assert geo.detectable == geo.isolable == 0


def test_reconstruction_variance() -> None:
    table = GeometryTable(ARRAY, SIGMA)
    geo = table[mask_of([0, 2, 4, 6, 7, 8])]
    # Monte Carlo of u = H a_hat from noisy measurements
    rng = np.random.default_rng(4)
    m = rng.normal(0.0, SIGMA, size=(200_000, 9))
    u = m @ geo.HP.T
    np.testing.assert_allclose(u.var(axis=0), geo.u_var, rtol=0.02)


def test_shared_tables_are_reused_and_bad_sigma_rejected() -> None:
    a = GeometryTable.shared(ARRAY, SIGMA)
    assert GeometryTable.shared(ARRAY, SIGMA.copy()) is a
    assert GeometryTable.shared(ARRAY, SIGMA * 2) is not a
    with pytest.raises(ConfigurationError, match="noise_sigma"):
        GeometryTable(ARRAY, [1.0, 2.0])
    with pytest.raises(ConfigurationError, match="mask"):
        GeometryTable(ARRAY, SIGMA).get(1 << 12)
