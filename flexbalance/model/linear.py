"""
The linearised design model of SPEC §1.4/§1.5.

State ``x = [τ, φ, φ̇, x_s1..x_s6]`` (N·m, rad, rad/s, structure states), inputs
``[u, d]`` (requested torque, disturbance torque, N·m), outputs ``[φ_m, φ̇_m, a_m]``
(rad, rad/s, m/s²).  ``a_m`` is the tangential acceleration ``l·ÿ_s`` of the IMU, positive in
the direction of positive φ; it has a feedthrough ``l d_s / I_0`` from the disturbance ``d``.
"""

from __future__ import annotations

from dataclasses import dataclass
import functools

import numpy as np
import scipy.linalg

from .parameters import PlantParameters
from .structure import structure

STATE_NAMES = ['tau', 'phi', 'dphi', 'xs1', 'xs2', 'xs3', 'xs4', 'xs5', 'xs6']
PLANT_INPUT_NAMES = ['u', 'd']
OUTPUT_NAMES = ['phi_m', 'dphi_m', 'a_m']
N_STATES = 9


@dataclass(frozen=True)
class LinearModel:
    """
    Continuous linear model ``ẋ = A x + B [u, d]ᵀ,  y = C x + D [u, d]ᵀ`` (plain arrays).

    Shapes: A (9, 9), B (9, 2), C (3, 9), D (3, 2).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray

    def to_statespace(self, dt=None):
        """
        As a python-control ``StateSpace`` with named states, inputs and outputs.

        ``dt=None`` gives the continuous model; pass a sample period to get the ZOH model.
        """
        import control  # slow to import and needed only here: not on every import

        if dt is None:
            A, B, C, D, timebase = self.A, self.B, self.C, self.D, 0
        else:
            A, B = zoh(self.A, self.B, dt)
            C, D, timebase = self.C, self.D, dt
        return control.ss(
            A,
            B,
            C,
            D,
            timebase,
            states=STATE_NAMES,
            inputs=PLANT_INPUT_NAMES,
            outputs=OUTPUT_NAMES,
            name='flexible_pendulum',
        )

    def discretise(self, dt: float) -> 'LinearModel':
        """Zero-order-hold discretisation at sample period ``dt`` (s)."""
        Ad, Bd = zoh(self.A, self.B, dt)
        return LinearModel(Ad, Bd, self.C.copy(), self.D.copy())


@functools.lru_cache(maxsize=None)
def _blas_pools():
    """Return the process's BLAS thread pools (found once: the libraries' scan costs ms)."""
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


def one_blas_thread():
    """
    Return a context manager running BLAS on one thread, the thread counts restored on exit.

    For the package's small matrices (a model's 11 × 11, a closed loop's ≤ 45 × 45): OpenBLAS's
    threads only add their wake-ups, and on a loaded host they wait for a core for milliseconds
    per call.  The plant's set-up, the tuner, the joint robustness, autotune and the
    identification run under it.
    """
    return _blas_pools().limit(limits=1, user_api='blas')


def row_order_matrix(matrix) -> np.ndarray:
    """
    Return ``matrix``'s values laid out so that numpy forms the products ``x @ m`` in row order.

    numpy hands a product to BLAS only when the matrix's last axis is contiguous; on this
    layout (every second element of a buffer twice as wide) it runs its own loop, each sum
    ``Σ_i x_i m_ij`` accumulated from zero, ``i = 0`` upwards.  The compiled sample loop
    (:mod:`flexbalance.simulation.kernel`) forms its sums so, and BLAS's order is its own (and
    the CPU's): with a quantised IMU a last-bit difference moves a sample across a rounding
    boundary, and the trajectories part.

    Parameters
    ----------
    matrix : array_like, shape (..., R, C)
        The matrix, or a stack of them.

    Returns
    -------
    ndarray, shape (..., R, C)
        A view with the same values (its own buffer).

    """
    values = np.asarray(matrix, dtype=float)
    buffer = np.zeros(values.shape[:-1] + (2 * values.shape[-1],))
    view = buffer[..., ::2]
    view[...] = values
    return view


def zoh(A: np.ndarray, B: np.ndarray, dt: float):
    """
    Discretise exactly with a zero-order hold: ``(e^{A dt}, ∫₀^dt e^{A s} ds B)``.

    One matrix exponential of the augmented matrix (Van Loan).
    """
    n, m = A.shape[0], B.shape[1]
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A * dt
    M[:n, n:] = B * dt
    E = scipy.linalg.expm(M)
    return E[:n, :n], E[:n, n:]


def linear_model(params: PlantParameters) -> LinearModel:
    """Linearised plant (sin φ ≈ φ) of SPEC §1.4 with the IMU outputs of §1.5."""
    s = structure(params)
    I0 = params.inertia_joint
    mgl = params.gravity_torque_gain
    length = params.length
    T = params.actuator_time_constant

    A = np.zeros((9, 9))
    A[0, 0] = -1.0 / T
    A[1, 2] = 1.0
    A[2, 0] = 1.0 / I0
    A[2, 1] = mgl / I0
    A[3:, 1] = s.b
    A[3:, 3:] = s.A

    B = np.zeros((9, 2))
    B[0, 0] = 1.0 / T
    B[2, 1] = 1.0 / I0

    C = np.zeros((3, 9))
    C[0, 1] = s.d
    C[0, 3:] = s.c
    C[1, 1] = s.c @ s.b
    C[1, 2] = s.d
    C[1, 3:] = s.c @ s.A
    C[2, 0] = length * s.d / I0
    C[2, 1] = length * (s.c @ s.A @ s.b) + s.d * mgl * length / I0
    C[2, 2] = length * (s.c @ s.b)
    C[2, 3:] = length * (s.c @ s.A @ s.A)

    D = np.zeros((3, 2))
    D[2, 1] = length * s.d / I0
    return LinearModel(A, B, C, D)


def linear_statespace(params: PlantParameters, dt=None):
    """Shortcut: the python-control ``StateSpace`` of :func:`linear_model` (ZOH if ``dt``)."""
    return linear_model(params).to_statespace(dt)
