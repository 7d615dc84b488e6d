"""Tests of mairl_jax.run.metrics: Pearson, EPIC invariances and range, normalised return."""
import numpy as np
import pytest

from mairl_jax.run.metrics import canonicalize, epic_distance, normalized_return, pearson, shaped, state_reward_to_sas

S, A, GAMMA = 25, 5, 0.9


def test_pearson_hand_computed():
    # x = [1,2,3], y = [1,3,2]: centred (-1,0,1), (-1,1,0): cov 1, norms sqrt(2) each -> 0.5
    assert pearson([1, 2, 3], [1, 3, 2]) == pytest.approx(0.5)
    assert pearson([[1, 2], [3, 4]], [2, 4, 6, 8]) == pytest.approx(1.0)
    assert pearson([1, 2, 3], [3, 2, 1]) == pytest.approx(-1.0)


def test_pearson_constant_is_zero():
    assert pearson([1, 1, 1], [1, 2, 3]) == 0.0
    assert pearson([1, 2, 3], np.full(3, 7.0)) == 0.0
    assert not np.isnan(pearson(np.zeros(5), np.zeros(5)))


def test_epic_invariant_to_shaping_and_affine():
    rng = np.random.default_rng(0)
    r = rng.normal(size=(S, A, S))
    phi = rng.normal(size=S)
    assert epic_distance(r, 3 * shaped(r, phi, GAMMA) + 2, GAMMA) == pytest.approx(0.0, abs=1e-6)
    np.testing.assert_allclose(canonicalize(shaped(r, phi, GAMMA), GAMMA), canonicalize(r, GAMMA), atol=1e-10)


def test_epic_negation_is_one_and_range():
    rng = np.random.default_rng(1)
    r = rng.normal(size=(S, A, S))
    assert epic_distance(r, -r, GAMMA) == pytest.approx(1.0, abs=1e-9)
    for seed in range(5):
        r1, r2 = np.random.default_rng(seed + 10).normal(size=(2, S, A, S))
        d = epic_distance(r1, r2, GAMMA)
        assert 0.0 <= d <= 1.0
        assert d > 0.3


def test_state_reward_to_sas():
    r = np.arange(S, dtype=float)
    sas = state_reward_to_sas(r, A)
    assert sas.shape == (S, A, S)
    assert sas[3, 2, 17] == 3.0
    assert epic_distance(sas, state_reward_to_sas(2 * r - 1, A), GAMMA) == pytest.approx(0.0, abs=1e-6)


def test_normalized_return():
    assert normalized_return(5.0, 1.0, 9.0) == pytest.approx(0.5)
    assert normalized_return(1.0, 1.0, 9.0) == 0.0
    assert normalized_return(9.0, 1.0, 9.0) == 1.0
    assert normalized_return(-3.0, 1.0, 9.0) == pytest.approx(-0.5)
    assert np.isnan(normalized_return(1.0, 2.0, 2.0))
