"""Ring matrices H, rho, delta (eqs 7-10) and the cross-coupling error integrator (eqs 10-11)."""

from __future__ import annotations

import numpy as np
import pytest

from baselines.coupling import (
    DELTA,
    RHO,
    CrossCoupledErrors,
    H,
    P,
    laplacian,
    sync_error,
)

E = np.array([1.0, 2.0, 4.0, 8.0])


def test_shift_matrix_maps_each_joint_to_its_successor_and_joint4_to_joint1():
    expected = np.array(
        [
            [0, 1, 0, 0],
            [0, 0, 1, 0],
            [0, 0, 0, 1],
            [1, 0, 0, 0],
        ],
        dtype=float,
    )
    np.testing.assert_array_equal(P, expected)
    np.testing.assert_array_equal(P @ E, [2.0, 4.0, 8.0, 1.0])  # (P e)_i = e_{i+1}


def test_h_is_eq7_synchronization_error():
    expected = np.array(
        [
            [1, -1, 0, 0],
            [0, 1, -1, 0],
            [0, 0, 1, -1],
            [-1, 0, 0, 1],
        ],
        dtype=float,
    )
    np.testing.assert_array_equal(H, expected)
    # eps_i = e_i - e_{i+1}, eps_4 = e_4 - e_1
    np.testing.assert_array_equal(sync_error(E), [1 - 2, 2 - 4, 4 - 8, 8 - 1])


def test_rho_differences_each_eps_with_its_predecessor():
    expected = np.array(
        [
            [1, 0, 0, -1],
            [-1, 1, 0, 0],
            [0, -1, 1, 0],
            [0, 0, -1, 1],
        ],
        dtype=float,
    )
    np.testing.assert_array_equal(RHO, expected)
    eps = np.array([-1.0, -2.0, -4.0, 7.0])
    # (rho eps)_i = eps_i - eps_{i-1}, eps_0 := eps_4 (eq 8)
    np.testing.assert_array_equal(RHO @ eps, [-1 - 7, -2 + 1, -4 + 2, 7 + 4])


def test_delta_is_the_ring_laplacian_and_equals_rho_h_and_h_rho():
    expected = np.array(
        [
            [2, -1, 0, -1],
            [-1, 2, -1, 0],
            [0, -1, 2, -1],
            [-1, 0, -1, 2],
        ],
        dtype=float,
    )
    np.testing.assert_array_equal(DELTA, expected)
    np.testing.assert_array_equal(RHO @ H, expected)
    np.testing.assert_array_equal(H @ RHO, expected)
    np.testing.assert_array_equal(2 * np.eye(4) - P - P.T, expected)
    np.testing.assert_array_equal(DELTA, DELTA.T)
    # (delta e)_i = 2 e_i - e_{i-1} - e_{i+1}
    np.testing.assert_array_equal(laplacian(E), [2 - 8 - 2, 4 - 1 - 4, 8 - 2 - 8, 16 - 4 - 1])


def test_delta_is_only_positive_semidefinite_with_null_space_ones():
    eig = np.sort(np.linalg.eigvalsh(DELTA))
    np.testing.assert_allclose(eig, [0.0, 2.0, 2.0, 4.0], atol=1e-12)
    np.testing.assert_array_equal(DELTA @ np.ones(4), np.zeros(4))
    assert np.linalg.matrix_rank(DELTA) == 3  # null space is exactly span(ones)
    ones = np.ones(4)
    assert ones @ DELTA @ ones == 0.0  # not positive definite (Remark 1 overstates it)


def test_matrices_are_read_only():
    for m in (P, H, RHO, DELTA):
        with pytest.raises(ValueError):
            m[0, 0] = 5.0


def test_helpers_equal_the_matrices_and_apply_row_by_row():
    rng = np.random.default_rng(0)
    batch = rng.normal(size=(5, 4))
    np.testing.assert_allclose(sync_error(batch), batch @ H.T, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(laplacian(batch), batch @ DELTA.T, rtol=1e-14, atol=1e-15)
    for row in range(5):  # bit for bit the same as the row alone
        np.testing.assert_array_equal(sync_error(batch)[row], sync_error(batch[row]))
        np.testing.assert_array_equal(laplacian(batch)[row], laplacian(batch[row]))


def test_cross_coupled_errors_hand_values_and_state_untouched():
    src = CrossCoupledErrors(np.array([2.0, 2.0, 1.0, 0.5]))
    e = np.array([[0.5, -1.0, 0.25, 0.0]])
    de = np.array([[1.0, 0.0, 4.0, -3.0]])
    state = {"sync_integral": np.array([[0.01, 0.0, -0.02, 0.0]])}
    before = state["sync_integral"].copy()
    dt = 1e-3
    sig, new = src.signals(state, e, de, dt)
    # per joint: (delta x)_i = 2 x_i - x_{i-1} - x_{i+1}
    d_e = [2 * 0.5 - 0.0 - (-1.0), 2 * -1.0 - 0.5 - 0.25, 2 * 0.25 - (-1.0) - 0.0, 0 - 0.25 - 0.5]
    d_de = [2 * 1.0 - (-3.0) - 0.0, 0.0 - 1.0 - 4.0, 2 * 4.0 - 0.0 - (-3.0), 2 * -3.0 - 4.0 - 1.0]
    integral = [0.01 + d_e[0] * dt, 0.0 + d_e[1] * dt, -0.02 + d_e[2] * dt, 0.0 + d_e[3] * dt]
    beta = [2.0, 2.0, 1.0, 0.5]
    np.testing.assert_allclose(new["sync_integral"][0], integral, rtol=1e-15)
    np.testing.assert_allclose(
        sig.e[0], [e[0, i] + beta[i] * integral[i] for i in range(4)], rtol=1e-15
    )  # eq 10
    np.testing.assert_allclose(
        sig.de[0], [de[0, i] + beta[i] * d_e[i] for i in range(4)], rtol=1e-15
    )  # eq 11
    np.testing.assert_allclose(sig.dde_ff[0], [beta[i] * d_de[i] for i in range(4)], rtol=1e-15)
    np.testing.assert_array_equal(state["sync_integral"], before)


def test_beta_zero_gives_the_plain_errors():
    src = CrossCoupledErrors(np.zeros(4))
    e = np.array([[0.3, -0.1, 0.7, 0.2]])
    de = np.array([[1.0, 2.0, -3.0, 4.0]])
    sig, _ = src.signals({"sync_integral": np.array([[5.0, -5.0, 1.0, 2.0]])}, e, de, 1e-3)
    np.testing.assert_array_equal(sig.e, e)
    np.testing.assert_array_equal(sig.de, de)
    np.testing.assert_array_equal(sig.dde_ff, np.zeros((1, 4)))


def test_e_star_dot_of_eq11_is_the_time_derivative_of_e_star_of_eq10():
    """For e(t) = e0 + v t, the rectangle-rule e* advances by exactly e*_dot dt."""
    src = CrossCoupledErrors(np.full(4, 2.0))
    e0 = np.array([0.2, -0.4, 0.1, 0.05])
    v = np.array([1.0, 0.5, -2.0, 0.0])
    dt = 1e-3
    state = {"sync_integral": np.zeros((1, 4))}
    previous = None
    for n in range(50):
        e = (e0 + v * n * dt)[None]
        sig, state = src.signals(state, e, v[None], dt)
        if previous is not None:
            np.testing.assert_allclose((sig.e - previous) / dt, sig.de, rtol=1e-9, atol=1e-9)
        previous = sig.e


def test_invalid_beta_is_refused():
    with pytest.raises(ValueError, match="beta"):
        CrossCoupledErrors(np.array([1.0, -1.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match="beta"):
        CrossCoupledErrors(np.array([1.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match="beta"):
        CrossCoupledErrors(np.array([1.0, np.nan, 1.0, 1.0]))
