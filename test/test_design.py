"""Design tools (flexbalance.schemes.design) against textbook cases and second methods."""

import control
from flexbalance.model.linear import linear_model, zoh
from flexbalance.model.parameters import PlantParameters
from flexbalance.schemes import design
from flexbalance.schemes import SchemeParameterError
from flexbalance.schemes.design import DesignError
import numpy as np
import pytest

PLANT = PlantParameters()


def _disguise(A, B, C, seed=1):
    """Return a random similarity transform: controllability/observability must not change."""
    T = np.random.default_rng(seed).normal(size=A.shape) + 3 * np.eye(A.shape[0])
    Ti = np.linalg.inv(T)
    return T @ A @ Ti, T @ B, C @ Ti


# ---- Hautus ----------------------------------------------------------------------------------
def test_hautus_detects_uncontrollable_and_unobservable_mode():
    # two decoupled modes, input and output touch only the first: mode 2 is neither
    # controllable nor observable (textbook: Kailath, Linear Systems, §2.4)
    A = np.diag([1.1, 0.5])
    B = np.array([[1.0], [0.0]])
    C = np.array([[1.0, 0.0]])
    for A_, B_, C_ in [(A, B, C), _disguise(A, B, C)]:
        ok, bad = design.hautus_controllable(A_, B_)
        assert not ok and np.allclose(bad, [0.5])
        ok, bad = design.hautus_observable(A_, C_)
        assert not ok and np.allclose(bad, [0.5])


def test_hautus_double_integrator():
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    assert design.hautus_controllable(A, [0.0, 1.0])[0]  # force on the velocity
    assert not design.hautus_controllable(A, [1.0, 0.0])[0]  # acts on position only
    assert design.hautus_observable(A, [1.0, 0.0])[0]  # position measured
    assert not design.hautus_observable(A, [0.0, 1.0])[0]  # velocity only: position lost


def test_hautus_agrees_with_kalman_rank_on_random_systems():
    rng = np.random.default_rng(4)
    for _ in range(20):
        A = rng.normal(size=(4, 4))
        B = rng.normal(size=(4, 1))
        if rng.random() < 0.5:  # make it uncontrollable: B in an A-invariant subspace
            v = np.linalg.eig(A)[1]
            real = [i for i in range(4) if abs(np.linalg.eig(A)[0][i].imag) < 1e-12]
            if not real:
                continue
            B = np.real(v[:, real[0]])[:, None]
        ctrb = np.hstack([np.linalg.matrix_power(A, k) @ B for k in range(4)])
        assert design.hautus_controllable(A, B)[0] == (np.linalg.matrix_rank(ctrb) == 4)


def test_plant_model_controllable_from_u_and_observable_from_imu():
    lm = linear_model(PLANT)
    assert design.hautus_controllable(lm.A, lm.B[:, 0])[0]
    assert design.hautus_observable(lm.A, lm.C)[0]
    Ad, Bd = zoh(lm.A, lm.B, PLANT.sample_period)
    assert design.hautus_controllable(Ad, Bd[:, 0])[0]
    assert design.hautus_observable(Ad, lm.C)[0]


def test_linear_statespace_reexport_is_python_control():
    sys_ = design.linear_statespace(PLANT, PLANT.sample_period)
    assert isinstance(sys_, control.StateSpace) and sys_.dt == PLANT.sample_period


# ---- pole placement --------------------------------------------------------------------------
def test_place_poles_gives_requested_eigenvalues():
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [2.0, -1.0, 0.5]])
    B = np.array([[0.0], [0.0], [1.0]])
    poles = [-1.0, -2.0 + 1.0j, -2.0 - 1.0j]
    K = design.place_poles(A, B, poles)
    assert np.allclose(np.sort_complex(np.linalg.eigvals(A - B @ K)), np.sort_complex(poles))
    # single input: the gain is unique; Ackermann's formula is a second method
    ctrb = np.hstack([B, A @ B, A @ A @ B])
    phi = np.real(np.poly(poles))
    phiA = sum(c * np.linalg.matrix_power(A, 3 - i) for i, c in enumerate(phi))
    K_ack = np.array([[0.0, 0.0, 1.0]]) @ np.linalg.solve(ctrb, phiA)
    assert np.allclose(K, K_ack, rtol=1e-8)


def test_place_poles_refuses_repeated_poles_and_uncontrollable_pairs():
    A = np.array([[0.0, 1.0], [3.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    with pytest.raises(DesignError, match='repeated'):
        design.place_poles(A, B, [-2.0, -2.0])
    with pytest.raises(DesignError, match='not controllable'):
        design.place_poles(np.diag([1.0, 2.0]), [[1.0], [0.0]], [-1.0, -2.0])


# ---- LQR -------------------------------------------------------------------------------------
def test_dlqr_satisfies_riccati_and_matches_python_control():
    lm = linear_model(PLANT)
    Ad, Bd = zoh(lm.A, lm.B, PLANT.sample_period)
    b = Bd[:, :1]
    Q = 1.8e7 * np.outer(lm.C[0], lm.C[0])  # Cᵀ Q̃ C with Q̃ = diag(1.8e7, 0, 0)
    R = np.array([[1.0]])
    res = design.dlqr(Ad, b, Q, R)
    P = res.P
    # residual computed here from P alone
    S = R + b.T @ P @ b
    riccati = Ad.T @ P @ Ad - P - Ad.T @ P @ b @ np.linalg.inv(S) @ b.T @ P @ Ad + Q
    assert np.linalg.norm(riccati) <= 1e-8 * np.linalg.norm(P)
    assert np.allclose(res.K, np.linalg.inv(S) @ b.T @ P @ Ad, rtol=1e-10)
    K_ctrl, _, _ = control.dlqr(Ad, b, Q, R)
    assert np.allclose(res.K, K_ctrl, rtol=1e-6)
    assert np.max(np.abs(np.linalg.eigvals(Ad - b @ res.K))) < 1.0


def test_dlqr_rejects_bad_weights():
    A = np.array([[1.1]])
    with pytest.raises(DesignError, match='R must be positive definite'):
        design.dlqr(A, [[1.0]], [[1.0]], [[0.0]])
    with pytest.raises(DesignError, match='positive semi-definite'):
        design.dlqr(A, [[1.0]], [[-1.0]], [[1.0]])


def test_dlqr_refuses_a_model_without_stabilising_solution():
    # the unstable mode 1.2 is not reached by the input: no gain can stabilise it
    A = np.diag([1.2, 0.5])
    with pytest.raises(DesignError, match='not stabilisable'):
        design.dlqr(A, [[0.0], [1.0]], np.eye(2), [[1.0]])
    # a marginal mode the cost does not see: the DARE has no stabilising solution
    with pytest.raises(DesignError, match='hides the marginal'):
        design.dlqr(np.diag([1.0, 0.5]), [[1.0], [1.0]], np.diag([0.0, 1.0]), [[1.0]])


def test_stabilisability_and_detectability_look_only_at_unstable_modes():
    A = np.diag([0.5, 1.5])
    assert design.stabilisable(A, [[0.0], [1.0]])[0]  # the stable mode may be unreachable
    ok, bad = design.stabilisable(A, [[1.0], [0.0]])
    assert not ok and np.allclose(bad, [1.5])
    assert design.detectable(A, [[0.0, 1.0]])[0]
    assert not design.detectable(A, [[1.0, 0.0]])[0]


# ---- Kalman ----------------------------------------------------------------------------------
def test_kalman_update_and_predictor_gains():
    lm = linear_model(PLANT)
    Ad, _ = zoh(lm.A, lm.B, PLANT.sample_period)
    Q = np.diag([1e-12, 1e-4, 1e-3] + [1e-12] * 6)
    R = np.diag([5.7245e-9, 1.3231e-6, 1.6849e-3])
    kd = design.kalman_gains(Ad, lm.C, Q, R)
    assert np.allclose(kd.L_predictor, Ad @ kd.L_update, rtol=1e-12, atol=0)
    # python-control's dlqe returns the predictor gain A P Cᵀ (C P Cᵀ + R)⁻¹
    L_ctrl, P_ctrl, _ = control.dlqe(Ad, np.eye(9), lm.C, Q, R)
    assert np.allclose(kd.L_predictor, L_ctrl, rtol=1e-5, atol=1e-9 * np.abs(L_ctrl).max())
    # the a-priori covariance is a fixed point of one predict/update cycle
    P = kd.P_prior
    P_post = P - P @ lm.C.T @ np.linalg.solve(lm.C @ P @ lm.C.T + R, lm.C @ P)
    assert np.allclose(kd.P_posterior, P_post, rtol=1e-6, atol=1e-12 * np.abs(P).max())
    assert np.allclose(Ad @ P_post @ Ad.T + Q, P, rtol=1e-6, atol=1e-9 * np.abs(P).max())


def test_kalman_without_stabilising_solution_is_refused():
    # the marginal mode (eigenvalue 1) is neither measured nor excited: not detectable
    A = np.diag([1.0, 0.5])
    C = np.array([[0.0, 1.0]])
    with pytest.raises(DesignError, match='not detectable'):
        design.kalman_gains(A, C, np.diag([0.0, 1.0]), np.array([[1.0]]))
    # measured but never excited by the process noise: the filter would stop tracking it
    with pytest.raises(DesignError, match='does not excite'):
        design.kalman_gains(A, [[1.0, 1.0]], np.diag([0.0, 1.0]), np.array([[1.0]]))
    with pytest.raises(DesignError, match='positive definite'):
        design.kalman_gains(np.diag([0.5, 0.2]), [[1.0, 1.0]], np.eye(2), [[0.0]])


# ---- feedforward -----------------------------------------------------------------------------
def test_static_feedforward_puts_imu_angle_at_reference():
    lm = linear_model(PLANT)
    Ad, Bd = zoh(lm.A, lm.B, PLANT.sample_period)
    b = Bd[:, 0]
    c = lm.C[0]
    M_x, M_u = design.static_feedforward(Ad, b, c, discrete=True)
    Mc_x, Mc_u = design.static_feedforward(lm.A, lm.B[:, 0], c, discrete=False)
    assert np.allclose(M_x, Mc_x, rtol=1e-8) and np.isclose(M_u, Mc_u, rtol=1e-8)
    # static physics: the torque holding the pendulum at angle φ is −m g l φ, and the
    # IMU angle equals φ at rest (the structure has static gain 1)
    assert np.isclose(M_u, -PLANT.gravity_torque_gain, rtol=1e-9)
    K = design.dlqr(Ad, b[:, None], np.outer(c, c) * 1.8e7, [[1.0]]).K[0]
    r = np.radians(1.0)
    A_cl = Ad - np.outer(b, K)
    x_ss = np.linalg.solve(np.eye(9) - A_cl, b * (M_u + K @ M_x) * r)
    assert np.isclose(c @ x_ss, r, rtol=1e-9)


# ---- errors ------------------------------------------------------------------------------------
def test_design_error_is_a_scheme_parameter_error():
    assert issubclass(DesignError, SchemeParameterError) and issubclass(DesignError, ValueError)
