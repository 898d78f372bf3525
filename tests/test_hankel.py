"""Data matrices and persistency-of-excitation diagnostics."""
import numpy as np
import pytest
from numpy.testing import assert_array_equal

from conftest import random_system, simulate
from identification.excitation import min_data_length, persistency_of_excitation
from identification.hankel import hankel, mosaic_hankel, page


def test_hankel_matches_definition():
    T, q, L = 9, 2, 3
    w = np.arange(T * q, dtype=float).reshape(T, q)
    H = hankel(w, L)
    assert H.shape == (q * L, T - L + 1)
    for i in range(L):
        for j in range(T - L + 1):
            assert_array_equal(H[i * q:(i + 1) * q, j], w[i + j])


def test_hankel_single_signal_and_bad_depth():
    H = hankel(np.arange(5.0), 2)
    assert_array_equal(H, [[0, 1, 2, 3], [1, 2, 3, 4]])
    with pytest.raises(ValueError, match="depth"):
        hankel(np.arange(5.0), 6)
    with pytest.raises(ValueError, match="depth"):
        hankel(np.arange(5.0), 0)


def test_page_matrix():
    w = np.arange(14.0).reshape(7, 2)
    P = page(w, 3)
    assert P.shape == (6, 2)
    assert_array_equal(P[:, 0], w[:3].ravel())
    assert_array_equal(P[:, 1], w[3:6].ravel())


def test_mosaic_columns_never_cross_boundaries():
    a = np.arange(10.0).reshape(5, 2)
    b = 100 + np.arange(8.0).reshape(4, 2)
    M = mosaic_hankel([a, b], 3)
    assert M.shape == (6, (5 - 2) + (4 - 2))
    assert_array_equal(M[:, :3], hankel(a, 3))
    assert_array_equal(M[:, 3:], hankel(b, 3))
    # a trajectory shorter than the depth contributes nothing
    M2 = mosaic_hankel([a, b[:2]], 3)
    assert_array_equal(M2, hankel(a, 3))


@pytest.mark.parametrize("bad, msg", [(np.array([[1.0, np.nan]]), "NaN"), (np.array([[1.0, np.inf]]), "inf"),
                                      (np.zeros((2, 2, 2)), "time-major")])
def test_bad_trajectories(bad, msg):
    with pytest.raises(ValueError, match=msg):
        hankel(bad, 1)


def test_generalized_pe_rank_on_noise_free_data():
    n, m, p, L = 4, 2, 2, 8
    sys = random_system(n, m, p, seed=5)
    u = np.random.default_rng(0).standard_normal((200, m))
    y, _ = simulate(sys, u)
    rep = persistency_of_excitation(u, y, depth=L, order=n)
    assert rep.input_rank == m * L
    assert rep.io_rank == m * L + n
    assert rep.generalized_pe and rep.inputs_exciting
    assert rep.estimated_order == n
    assert rep.min_length == min_data_length(m, L, n) == (m + 1) * L + n - 1
    assert rep.io_singular_values[m * L + n - 1] > 1e6 * rep.io_singular_values[m * L + n]
    assert "rank" in rep.summary()


def test_pe_detects_poor_excitation():
    u = np.ones((100, 1))  # a constant input excites nothing beyond order 1
    rep = persistency_of_excitation(u, depth=5)
    assert rep.input_rank == 1 and not rep.inputs_exciting


def test_pe_mosaic_lengths_must_match():
    with pytest.raises(ValueError, match="same lengths"):
        persistency_of_excitation([np.zeros((10, 1))], [np.zeros((9, 1))], depth=2)
