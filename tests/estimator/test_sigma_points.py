"""Sigma points, weights and the square-root updates against filterpy and dense algebra."""

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints
from hypothesis import given, settings
from hypothesis import strategies as st
from vdyn.estimator.sigma_points import (
    cholupdate,
    merwe_weights,
    sigma_points,
    solve_lower,
    solve_lower_t,
    tria,
    weighted_update,
)

from vdyn.errors import ConfigError


def _spd(rng, n=5):
    A = rng.normal(size=(n, n))
    return A @ A.T + 0.1 * np.eye(n)


@pytest.mark.parametrize("alpha,beta,kappa", [(1.0, 2.0, 0.0), (0.3, 2.0, 1.0), (1e-2, 2.0, 0.0)])
def test_weights_and_points_equal_filterpy(alpha, beta, kappa):
    rng = np.random.default_rng(0)
    ref = MerweScaledSigmaPoints(5, alpha, beta, kappa)
    w = merwe_weights(5, alpha, beta, kappa)
    np.testing.assert_array_equal(w.Wm, ref.Wm)
    np.testing.assert_array_equal(w.Wc, ref.Wc)
    P = _spd(rng)
    x = rng.normal(size=5)
    X = sigma_points(x, np.linalg.cholesky(P), w.gamma)
    np.testing.assert_allclose(X, ref.sigma_points(x, P), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(w.Wm @ X, x, atol=1e-12)  # the points keep the mean


def test_kappa_without_points_is_a_config_error():
    with pytest.raises(ConfigError, match="sigma_kappa"):
        merwe_weights(5, 1.0, 2.0, -5.0)


def test_tria_is_the_lower_factor_of_ata():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(15, 5))
    S = tria(A)
    np.testing.assert_allclose(S, np.linalg.cholesky(A.T @ A), rtol=1e-12, atol=1e-12)
    assert np.all(np.triu(S, 1) == 0.0)


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.01, 0.9))
def test_cholupdate_and_downdate(seed, frac):
    rng = np.random.default_rng(seed)
    P = _spd(rng)
    L = np.linalg.cholesky(P)
    v = rng.normal(size=5)
    L1, ok = cholupdate(L, v, 1.0)
    assert ok
    np.testing.assert_allclose(L1, np.linalg.cholesky(P + np.outer(v, v)), rtol=1e-9, atol=1e-12)
    # a downdate that stays positive definite: v scaled inside the ellipsoid of P
    u = v * np.sqrt(frac / (v @ np.linalg.solve(P, v)))
    L2, ok = cholupdate(L, u, -1.0)
    assert ok
    np.testing.assert_allclose(L2 @ L2.T, P - np.outer(u, u), rtol=1e-8, atol=1e-10)
    assert np.all(np.triu(L2, 1) == 0.0) and np.all(np.diagonal(L2) > 0)


def test_downdate_past_definiteness_is_flagged():
    L = np.eye(3)
    _, ok = cholupdate(L, np.array([0.0, 1.5, 0.0]), -1.0)
    assert not ok
    L3, ok = weighted_update(L, np.array([1.0, 0.0, 0.0]), -0.5)  # negative W0c
    assert ok
    np.testing.assert_allclose(L3 @ L3.T, np.diag([0.5, 1.0, 1.0]))


def test_triangular_solves():
    rng = np.random.default_rng(2)
    L = np.linalg.cholesky(_spd(rng, 3))
    B = rng.normal(size=(3, 5))
    np.testing.assert_allclose(L @ solve_lower(L, B), B, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(L.T @ solve_lower_t(L, B), B, rtol=1e-12, atol=1e-12)
    b = rng.normal(size=3)
    np.testing.assert_allclose(L @ solve_lower(L, b), b, rtol=1e-12, atol=1e-12)
