"""
The linear closed loop of any scheme with the ZOH-discretised linear plant.

Plant (ZOH at the sample period T_s): ``x_p⁺ = A_d x_p + b_u u + b_d d``,
``y = C x_p + d_y d``.  Scheme (linearised, see :meth:`Scheme.linear_form`):
``x_c⁺ = A_c x_c + B_c v``, ``u = C_c x_c + D_c v``, ``v = [y; φ_des; φ̇_des]``.

Closed loop: state ``[x_p; x_c]``, inputs ``w = [φ_des, φ̇_des, d]``, outputs
``[φ_m, φ̇_m, a_m, u]``.  The controller output at sample k acts over sample k (the plant
has no feedthrough from u to y, so there is no algebraic loop).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.linear import linear_model, zoh
from ..model.parameters import PlantParameters

CL_INPUTS = ['phi_des', 'dphi_des', 'd']
CL_OUTPUTS = ['phi_m', 'dphi_m', 'a_m', 'u']


@dataclass(frozen=True)
class ClosedLoop:
    """
    Discrete closed loop ``z⁺ = A z + B w,  o = C z + D w`` (see module docstring).

    Shapes: A (9+n, 9+n), B (9+n, 3), C (4, 9+n), D (4, 3); ``dt`` the sample period, s.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float

    @property
    def eigenvalues(self) -> np.ndarray:
        return np.linalg.eigvals(self.A)

    @property
    def spectral_radius(self) -> float:
        return float(np.max(np.abs(self.eigenvalues)))

    @property
    def is_stable(self) -> bool:
        return self.spectral_radius < 1.0

    def frequency_response(
        self, omega, input='d', output='phi_m', reference_rate=False  # noqa: A002 (python-control)
    ):
        """
        Return the complex frequency response at angular frequencies ``omega`` (rad/s).

        Parameters
        ----------
        omega : array_like
            Angular frequencies, rad/s.
        input : {"d", "phi_des"}
            Disturbance torque (G_d, rad/N·m for φ_m) or reference angle (G_r).
        output : one of ``CL_OUTPUTS``
            Output signal (``CL_OUTPUTS``).
        reference_rate : bool
            For ``input="phi_des"``: also feed ``φ̇_des = dφ_des/dt`` (an exact ``jω`` for a
            sampled sinusoid); otherwise ``φ̇_des = 0``.

        """
        omega = np.atleast_1d(np.asarray(omega, dtype=float))
        if output not in CL_OUTPUTS:
            raise ValueError(f'output: expected one of {CL_OUTPUTS}, got {output!r}')
        o = CL_OUTPUTS.index(output)
        n = self.A.shape[0]
        eye = np.eye(n)
        z = np.exp(1j * omega * self.dt)
        out = np.empty(omega.shape, dtype=complex)
        for k, (w, zk) in enumerate(zip(omega, z)):
            if input == 'd':
                bw = self.B[:, 2]
                dw = self.D[o, 2]
            elif input == 'phi_des':
                rate = 1j * w if reference_rate else 0.0
                bw = self.B[:, 0] + rate * self.B[:, 1]
                dw = self.D[o, 0] + rate * self.D[o, 1]
            else:
                raise ValueError(f"input: expected 'd' or 'phi_des', got {input!r}")
            out[k] = self.C[o] @ np.linalg.solve(zk * eye - self.A, bw) + dw
        return out

    def dc_gain(self, input='phi_des', output='phi_m') -> float:  # noqa: A002
        """Return static gain (z = 1) from ``input`` to ``output``."""
        return float(np.real(self.frequency_response([0.0], input, output)[0]))


def discrete_plant(plant: PlantParameters):
    """
    Return the ZOH plant of the closed loop: ``(A_d, b_u, b_d, C, d_y)``.

    Shapes (9, 9), (9,), (9,), (3, 9), (3,); memoised per parameter set (a frozen dataclass),
    since robustness studies and the tuner close many loops around the same plants.
    """
    hit = _PLANT_CACHE.get(plant)
    if hit is None:
        lm = linear_model(plant)
        Ad, Bd = zoh(lm.A, lm.B, plant.sample_period)
        hit = (Ad, Bd[:, 0].copy(), Bd[:, 1].copy(), lm.C, lm.D[:, 1].copy())
        if len(_PLANT_CACHE) > 256:
            _PLANT_CACHE.clear()
        _PLANT_CACHE[plant] = hit
    return hit


_PLANT_CACHE: dict = {}


def assemble(plant_d, controller):
    """
    Closed-loop ``(A, B, C, D)`` of a discrete plant and a linear controller.

    ``plant_d = (A_d, b_u, b_d, C_p, d_y)`` as :func:`discrete_plant` returns, optionally with
    a leading variant axis on every array (V plants at once); ``controller = (A_c, B_c, C_c,
    D_c)`` as :meth:`Scheme.linear_form` returns.  The results get the same leading axis.
    """
    Ad, bu, bd, Cp, dy = (np.asarray(a, dtype=float) for a in plant_d)
    Ac, Bc, Cc, Dc = controller
    lead = Ad.shape[:-2]
    n = Ac.shape[0]
    Dy, Dr = Dc[:3], Dc[3:]
    By, Br = Bc[:, :3], Bc[:, 3:]
    N = 9 + n
    DyCp = np.einsum('i,...ij->...j', Dy, Cp)
    Dydy = dy @ Dy
    A = np.zeros(lead + (N, N))
    B = np.zeros(lead + (N, 3))
    # u = Cc xc + Dy (Cp xp + dy d) + Dr r
    A[..., :9, :9] = Ad + bu[..., :, None] * DyCp[..., None, :]
    A[..., :9, 9:] = bu[..., :, None] * Cc
    A[..., 9:, :9] = np.einsum('ij,...jk->...ik', By, Cp)
    A[..., 9:, 9:] = Ac
    B[..., :9, :2] = bu[..., :, None] * Dr
    B[..., :9, 2] = bd + bu * Dydy[..., None]
    B[..., 9:, :2] = Br
    B[..., 9:, 2] = dy @ By.T
    C = np.zeros(lead + (4, N))
    D = np.zeros(lead + (4, 3))
    C[..., :3, :9] = Cp
    D[..., :3, 2] = dy
    C[..., 3, :9] = DyCp
    C[..., 3, 9:] = Cc
    D[..., 3, :2] = Dr
    D[..., 3, 2] = Dydy
    return A, B, C, D


def closed_loop(scheme, plant: PlantParameters | None = None) -> ClosedLoop:
    """
    Close the loop of ``scheme`` (designed for its own nominal plant) around ``plant``.

    ``plant`` defaults to the scheme's plant; pass a variant for robustness studies.
    """
    plant = plant or scheme.plant
    A, B, C, D = assemble(discrete_plant(plant), scheme.linear_form())
    return ClosedLoop(A, B, C, D, plant.sample_period)


def closed_loop_eigenvalues(scheme, plant: PlantParameters | None = None) -> np.ndarray:
    """Return the eigenvalues of :func:`closed_loop` of ``scheme`` and ``plant``."""
    return closed_loop(scheme, plant).eigenvalues
