"""Plant model (SPEC §1): structure, linear model, parameters — against independent results."""

import math

from flexbalance.model import (
    ContinuousPlant,
    element,
    linear_model,
    linear_statespace,
    load_ros_parameters,
    natural_frequency,
    nominal_parameters,
    ParameterError,
    PlantParameters,
    STATE_NAMES,
    structure,
    zoh,
)
from flexbalance.model.parameters import default_config_dir
from flexbalance.model.structure import element_transfer_function, single_canonical_form
import numpy as np
import pytest

P = nominal_parameters()


@pytest.mark.parametrize('i', range(3))
def test_element_frequency_response_equals_its_transfer_function(i):
    wp, wz = P.resonance_omegas[i], P.antiresonance_omegas[i]
    dp, dz = P.resonance_damping[i], P.antiresonance_damping[i]
    blk = element(wp, dp, wz, dz)
    w = np.logspace(-1, 3.2, 400)
    direct = element_transfer_function(1j * w, wp, dp, wz, dz)
    np.testing.assert_allclose(blk.frequency_response(w), direct, rtol=1e-9, atol=1e-12)


def test_chained_structure_has_unit_static_gain_and_the_given_poles_and_zeros():
    s = structure(P)
    assert abs(s.frequency_response([0.0])[0] - 1.0) < 1e-12
    poles = np.linalg.eigvals(s.A)
    upper = poles[poles.imag > 0]
    # damped frequency = imaginary part, damping = −Re/|p|
    np.testing.assert_allclose(np.sort(upper.imag) / (2 * np.pi), P.resonance_freqs_hz, rtol=1e-9)
    np.testing.assert_allclose(-upper.real / np.abs(upper), P.resonance_damping, rtol=1e-9)
    import control

    zeros = control.ss(s.A, s.b[:, None], s.c[None, :], [[s.d]]).zeros()
    zu = np.sort_complex(zeros[zeros.imag > 0])
    np.testing.assert_allclose(np.sort(zu.imag) / (2 * np.pi), P.antiresonance_freqs_hz, rtol=1e-7)
    np.testing.assert_allclose(-zu.real / np.abs(zu), P.antiresonance_damping, rtol=1e-6)


def test_chained_structure_equals_product_of_elements_and_is_far_better_conditioned():
    s = structure(P)
    single = single_canonical_form(P)
    w = np.logspace(0, 3, 300)
    product = np.ones_like(w, dtype=complex)
    for i in range(3):
        product *= element_transfer_function(
            1j * w,
            P.resonance_omegas[i],
            P.resonance_damping[i],
            P.antiresonance_omegas[i],
            P.antiresonance_damping[i],
        )
    np.testing.assert_allclose(s.frequency_response(w), product, rtol=1e-8)
    np.testing.assert_allclose(single.frequency_response(w), product, rtol=1e-5)
    cond_chain = np.linalg.cond(s.A)
    cond_single = np.linalg.cond(single.A)
    # the SPEC quotes ~1e4 for the chain and ~4e11 for the single canonical form
    assert cond_chain < 1e5
    assert cond_single > 1e11
    assert cond_single / cond_chain > 1e6


def test_structure_matrix_is_block_lower_triangular():
    A = structure(P).A
    for i in range(3):
        assert np.all(A[2 * i: 2 * i + 2, 2 * i + 2:] == 0.0)


def test_natural_frequency_from_damped():
    assert natural_frequency(9.8, 0.015) == pytest.approx(61.58, abs=0.01)  # SPEC ω_f,1
    assert natural_frequency(13.8, 0.015) == pytest.approx(86.71, abs=0.01)
    assert natural_frequency(15.7, 0.015) == pytest.approx(98.65, abs=0.01)


def test_linear_model_equals_finite_difference_jacobian_of_nonlinear_plant():
    lm = linear_model(P)
    cp = ContinuousPlant(P)
    x0 = np.zeros(9)
    eps = 1e-6
    A_fd = np.empty((9, 9))
    C_fd = np.empty((3, 9))
    for j in range(9):
        e = np.zeros(9)
        e[j] = eps
        A_fd[:, j] = (cp.derivatives(x0 + e, 0.0) - cp.derivatives(x0 - e, 0.0)) / (2 * eps)
        C_fd[:, j] = (cp.outputs(x0 + e) - cp.outputs(x0 - e)) / (2 * eps)
    B_fd = np.empty((9, 2))
    D_fd = np.empty((3, 2))
    for j, (du, dd) in enumerate([(eps, 0.0), (0.0, eps)]):
        B_fd[:, j] = (cp.derivatives(x0, du, dd) - cp.derivatives(x0, -du, -dd)) / (2 * eps)
        D_fd[:, j] = (cp.outputs(x0, du, dd) - cp.outputs(x0, -du, -dd)) / (2 * eps)
    scale = np.abs(lm.A).max()
    np.testing.assert_allclose(lm.A, A_fd, rtol=1e-6, atol=1e-8 * scale)
    np.testing.assert_allclose(lm.B, B_fd, rtol=1e-6, atol=1e-10)
    np.testing.assert_allclose(lm.C, C_fd, rtol=1e-6, atol=1e-8 * np.abs(lm.C).max())
    np.testing.assert_allclose(lm.D, D_fd, rtol=1e-6, atol=1e-12)


def test_unstable_pole_is_sqrt_mgl_over_I0():
    lam = math.sqrt(P.mass * P.gravity * P.length / (P.inertia_cog + P.mass * P.length**2))
    eig = np.linalg.eigvals(linear_model(P).A)
    real = eig[np.abs(eig.imag) < 1e-9].real
    assert np.min(np.abs(real - lam)) < 1e-9
    assert np.min(np.abs(real + lam)) < 1e-9


def test_statespace_has_named_signals_and_zoh_matches_second_method():
    import control

    sys_c = linear_statespace(P)
    assert sys_c.state_labels == STATE_NAMES
    assert sys_c.input_labels == ['u', 'd']
    assert sys_c.output_labels == ['phi_m', 'dphi_m', 'a_m']
    sys_d = linear_statespace(P, dt=P.sample_period)
    assert sys_d.dt == P.sample_period
    ref = control.c2d(
        control.ss(sys_c.A, sys_c.B, sys_c.C, sys_c.D), P.sample_period, method='zoh'
    )
    np.testing.assert_allclose(sys_d.A, ref.A, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(sys_d.B, ref.B, rtol=1e-9, atol=1e-14)


def test_zoh_of_scalar_system_is_analytic():
    a, b, h = -3.0, 2.0, 0.1
    Ad, Bd = zoh(np.array([[a]]), np.array([[b]]), h)
    assert Ad[0, 0] == pytest.approx(math.exp(a * h))
    assert Bd[0, 0] == pytest.approx(b / a * (math.exp(a * h) - 1))


# ---- parameters -----------------------------------------------------------------------------
@pytest.mark.parametrize(
    'change, field',
    [
        ({'mass': 0.0}, 'mass'),
        ({'mass': -1.0}, 'mass'),
        ({'length': float('nan')}, 'length'),
        ({'resonance_damping': (0.015, 1.0, 0.015)}, 'resonance_damping[1]'),
        ({'resonance_freqs_hz': (12.0, 13.8, 15.7)}, 'resonance_freqs_hz[0]'),
        ({'antiresonance_freqs_hz': (11.0, 14.6)}, 'antiresonance_freqs_hz'),
        ({'torque_max': 'a lot'}, 'torque_max'),
        ({'actuator_time_constant': float('inf')}, 'actuator_time_constant'),
    ],
)
def test_invalid_parameters_are_rejected_naming_the_field(change, field):
    with pytest.raises(ParameterError) as err:
        P.replace(**change)
    assert str(err.value).startswith(field)


def test_parameter_error_is_a_value_error():
    assert issubclass(ParameterError, ValueError)


def test_config_file_holds_the_nominal_parameters():
    path = default_config_dir() / 'plant.yaml'
    assert PlantParameters.from_yaml(path) == nominal_parameters()


def test_typo_in_parameter_file_is_rejected(tmp_path):
    f = tmp_path / 'plant.yaml'
    f.write_text('plant:\n  ros__parameters:\n    masss: 60.0\n')
    with pytest.raises(ParameterError, match='masss'):
        PlantParameters.from_yaml(f)
    assert load_ros_parameters(f, 'plant') == {'masss': 60.0}


def test_round_trip_through_dict():
    assert PlantParameters.from_dict(P.to_dict()) == P


def _row_order_sums(x, m):
    """``x @ m`` with each sum accumulated from zero in row order, in Python floats."""
    columns = []
    for j in range(len(m[0])):
        total = 0.0
        for i, xi in enumerate(x):
            total += xi * m[i][j]
        columns.append(total)
    return columns


def test_products_with_a_row_order_matrix_are_summed_in_row_order():
    """
    The compiled sample loop forms its sums so; BLAS's order differs in the last bit.

    The vectors span twelve decades, so most sums round differently in another order.  (A
    matrix-matrix product numpy hands to BLAS whatever the layout: the plant makes none.)
    """
    from flexbalance.model.linear import row_order_matrix

    rng = np.random.default_rng(8)
    m = rng.standard_normal((2, 11, 12)) * 10.0 ** rng.uniform(-6, 6, (2, 11, 12))
    x = rng.standard_normal((2, 11)) * 10.0 ** rng.uniform(-6, 6, (2, 11))
    laid_out = row_order_matrix(m)
    np.testing.assert_array_equal(laid_out, m)
    want = np.array([_row_order_sums(x[v].tolist(), m[v].tolist()) for v in range(2)])
    assert np.array_equal(x[0] @ laid_out[0], want[0])  # one plant
    assert np.array_equal(np.matmul(x[:, None, :], laid_out)[:, 0], want)  # a batch
