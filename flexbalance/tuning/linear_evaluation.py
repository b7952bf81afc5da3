"""
Fast linear evaluation of one parameter set on a set of plants (the tuner's inner loop).

For a candidate the scheme is designed once for the nominal plant, and its linear form is
closed around every plant of the set at once (:func:`flexbalance.analysis.closed_loop.assemble`
with a variant axis).  Then, per plant:

* **eigenvalues** of the closed loop (after diagonal balancing with the nominal loop's
  scaling): the spectral radius, and a modal form ``G(z) = Σ_i r_i / (z − λ_i) + d`` of the
  three responses the measures need — ``G_d`` (d → φ_m), ``G_r`` (φ_des → φ_m) and the input
  sensitivity ``S`` (a signal added at the plant input → plant input).  Each response is then
  a sum over the poles at any frequency, vectorised over plants and frequencies.  A plant
  whose eigenvector matrix is too ill-conditioned for that uses direct solves instead;
* **peaks** of ``|G_d|`` in each resonance band (:func:`~flexbalance.analysis.frequency_response.
  resonance_bands`): a grid plus the frequencies of the closed-loop poles in the band, then
  two local refinements (each 10× finer);
* **bandwidth** ``ω_c`` of ``G_r``: first 3 dB crossing on a log grid, refined twice;
* **disk margin** at the plant input, balanced (skew 0, as ``control.disk_margins``):
  ``α = 1 / max_ω |S − 1/2|`` and the gain (dB) and phase (deg) margins of that disk;
* **step and impulse** responses on the discrete linear loop (SPEC §3 scenarios, from rest):
  the unit-step responses of (φ_des, d) → (φ_m, u) at every sample by block powers of the
  input-augmented loop, ``y[jK + m] = (c Ā^m)(Ā^{K j} ζ₀)`` (``K + N/K`` small products
  instead of N), and the impulse as a sum of shifted steps.  The SPEC §4 measures are the
  same functions (:mod:`flexbalance.analysis.time_domain`) that measure the simulator.

Every measure is an array over the plants (NaN where a plant's loop is unstable).
"""

from __future__ import annotations

from dataclasses import dataclass
import functools
import math
from typing import Mapping, Optional

import numpy as np
from scipy.linalg import matrix_balance

from .linear_evaluation_compiled import clipped_steps, ENDED, modal_sum, OVER_BUDGET
from ..analysis.closed_loop import discrete_plant
from ..analysis.frequency_response import resonance_bands, THREE_DB
from ..analysis.performance import EvaluationSettings
from ..model.parameters import PlantParameters
from ..simulation.scenarios import impulse_scenario, step_scenario

#: measure name → (unit, description); every one is an array over the plants.
MEASURES = {
    'spectral_radius': ('1', 'largest |eigenvalue| of the discrete closed loop (< 1: stable)'),
    'settling_time_s': ('s', '5 % settling time of the step'),
    'overshoot_pct': ('%', 'overshoot of the step'),
    'impulse_max_deg': ('°', 'largest φ_m after the impulse'),
    'impulse_min_deg': ('°', 'smallest φ_m after the impulse'),
    'effort_peak_nm': ('N·m', 'peak |u| after the impulse'),
    'effort_rms_nm': ('N·m', 'RMS of u after the impulse'),
    'saturation_time_s': ('s', 'time with |u| ≥ T_max after the impulse'),
    'bandwidth_hz': ('Hz', '−3 dB bandwidth of G_r'),
    'resonance_peak_1_db': ('dB', '|G_d| peak near structural resonance 1'),
    'resonance_peak_2_db': ('dB', '|G_d| peak near structural resonance 2'),
    'resonance_peak_3_db': ('dB', '|G_d| peak near structural resonance 3'),
    'disk_margin': ('1', 'balanced disk margin α at the plant input'),
    'disk_gain_margin_db': ('dB', 'gain margin of the disk'),
    'disk_phase_margin_deg': ('°', 'phase margin of the disk'),
}
TIME_MEASURES = (
    'settling_time_s', 'overshoot_pct', 'impulse_max_deg', 'impulse_min_deg',
    'effort_peak_nm', 'effort_rms_nm', 'saturation_time_s',
)
_MODAL_RTOL = 1e-7  # modal vs direct G_d above which a plant's responses use direct solves


@dataclass(frozen=True)
class PlantSet:
    """
    The plants a candidate is evaluated on, nominal first, with their discrete models stacked.

    Attributes
    ----------
    names : tuple of str
    plants : tuple of PlantParameters
    matrices : tuple of arrays
        ``(A_d, b_u, b_d, C_p, d_y)`` with a leading plant axis.
    bands_hz : ndarray, shape (V, 3, 2)
        Each plant's resonance search bands.

    """

    names: tuple
    plants: tuple
    matrices: tuple
    bands_hz: np.ndarray

    @classmethod
    def from_mapping(cls, plants: Mapping[str, PlantParameters]) -> 'PlantSet':
        names = tuple(plants)
        if not names:
            raise ValueError('variants: need at least one plant')
        values = tuple(plants[n] for n in names)
        dts = {p.sample_period for p in values}
        if len(dts) != 1:
            raise ValueError(f'variants: all plants need the same sample period, got {dts}')
        parts = [discrete_plant(p) for p in values]
        matrices = tuple(np.stack([part[i] for part in parts]) for i in range(5))
        bands = np.array([resonance_bands(p) for p in values])
        return cls(names, values, matrices, bands)

    @property
    def nominal(self) -> PlantParameters:
        return self.plants[0]

    @property
    def dt(self) -> float:
        return self.plants[0].sample_period

    def __len__(self):
        return len(self.names)


@dataclass(frozen=True)
class FastSettings:
    """
    Resolution of the fast evaluation.

    Attributes
    ----------
    step_observe_s, impulse_observe_s : float
        Observation after the step / impulse start, s (as the report's evaluation).
    impulse_torque_nm : float or None
        Torque of the impulse, N·m (None: SPEC §3's, the scenario's default).
    time_on_variants : bool
        Also compute the step and impulse measures on every plant (default: nominal only).
    block : int
        Block length K of the block-power time responses.
    peak_grid, peak_refinements : int
        Points per resonance band, and refinement rounds (21 points, 10× finer, each).
    bandwidth_grid : int
        Log grid points for the −3 dB search from 0.01 Hz to ``bandwidth_f_max_hz``.
    margin_grid : int
        Log grid points from 0.01 Hz to 0.98·Nyquist for the disk margin (plus the bands).

    """

    step_observe_s: float = EvaluationSettings.step_observe_s
    impulse_observe_s: float = EvaluationSettings.impulse_observe_s
    impulse_torque_nm: Optional[float] = None
    time_on_variants: bool = False
    block: int = 64
    peak_grid: int = 40
    peak_refinements: int = 2
    bandwidth_grid: int = 80
    bandwidth_f_max_hz: float = 50.0
    margin_grid: int = 120


class Modal:
    """
    Modal form of the three responses of a stack of closed loops (see the module docstring).

    Parameters
    ----------
    A, B, C, D : arrays with a leading plant axis (closed loops of :func:`assemble`)
    dt : float
        Sample period, s.
    b_w : array (V, N)
        How a signal added to the command at the plant input enters each loop's state (the
        plant's input vector, zero on the controller states): the input sensitivity's input.
    check_hz : array (V,)
        Frequency per plant where the modal form is checked against a direct solve (a point
        near the first resonance); a plant that disagrees uses direct solves.

    """

    # response name → (input column or 'w', output row)
    CHANNELS = {'G_d': (2, 0), 'G_r': (0, 0), 'S': ('w', 3)}

    def __init__(self, A, B, C, D, dt, b_w, check_hz):
        self.dt = dt
        V = A.shape[0]
        _, (scale, _) = matrix_balance(A[0], permute=False, separate=True)
        Ab = A / scale[:, None] * scale[None, :]
        inputs = np.stack([B[:, :, 2], B[:, :, 0], b_w], axis=-1) / scale[None, :, None]
        self.lam, vec = np.linalg.eig(Ab)
        self.spectral_radius = np.max(np.abs(self.lam), axis=1)
        self.stable = self.spectral_radius < 1.0
        self._direct = np.zeros(V, dtype=bool)
        with np.errstate(all='ignore'):
            w = np.linalg.solve(vec, inputs.astype(complex))
        rows = np.einsum('vn,vnm->vm', C[:, 0, :] * scale, vec), np.einsum(
            'vn,vnm->vm', C[:, 3, :] * scale, vec
        )
        self.residues = {
            'G_d': rows[0] * w[:, :, 0],
            'G_r': rows[0] * w[:, :, 1],
            'S': rows[1] * w[:, :, 2],
        }
        self.feedthrough = {'G_d': D[:, 0, 2], 'G_r': D[:, 0, 0], 'S': np.ones(V)}
        self._raw = (Ab, inputs, C * scale[None, None, :], D)
        self._direct = ~self._modal_agrees(check_hz)

    def _modal_agrees(self, f_hz):
        """Per plant: the modal G_d equals a direct solve at ``f_hz`` (else: near-defective)."""
        z = np.exp(2j * math.pi * np.asarray(f_hz, dtype=float) * self.dt)
        Ab, inputs, C, _ = self._raw
        N = Ab.shape[-1]
        with np.errstate(all='ignore'):
            x = np.linalg.solve(z[:, None, None] * np.eye(N) - Ab, inputs[:, :, :1] + 0j)
            direct = np.einsum('vn,vn->v', C[:, 0], x[:, :, 0]) + self.feedthrough['G_d']
            modal = np.einsum('vn,vn->v', self.residues['G_d'], 1.0 / (z[:, None] - self.lam))
            modal += self.feedthrough['G_d']
            err = np.abs(modal - direct) / np.abs(direct)
        return err < _MODAL_RTOL

    def response(self, name, f_hz) -> np.ndarray:
        """``name`` (G_d, G_r or S) at ``f_hz`` of shape (F,) or (V, F); returns (V, F)."""
        f = np.asarray(f_hz, dtype=float)
        V = self.lam.shape[0]
        f = np.broadcast_to(f, (V, f.shape[-1]))
        z = np.exp(2j * math.pi * f * self.dt)
        out = modal_sum(self.residues[name], self.lam, z, self.feedthrough[name])
        for v in np.nonzero(self._direct)[0]:
            out[v] = self._direct_response(name, v, z[v])
        return out

    def _direct_response(self, name, v, z):
        Ab, inputs, C, D = self._raw
        col = {'G_d': 0, 'G_r': 1, 'S': 2}[name]
        row = self.CHANNELS[name][1]
        N = Ab.shape[-1]
        lhs = z[:, None, None] * np.eye(N) - Ab[v]
        x = np.linalg.solve(lhs, np.broadcast_to(inputs[v, :, col], (len(z), N))[..., None])
        return x[..., 0] @ C[v, row] + self.feedthrough[name][v]

    def pole_frequencies_hz(self) -> np.ndarray:
        """Damped frequencies ``|Im ln λ| / (2π T)`` of the closed-loop poles, (V, N)."""
        with np.errstate(all='ignore'):
            return np.abs(np.log(self.lam.astype(complex)).imag) / (2 * math.pi * self.dt)


@functools.lru_cache(maxsize=64)
def _grid(kind, start, stop, n):
    """``np.linspace`` (``'lin'``) or ``np.geomspace`` (``'log'``), made once (read-only)."""
    out = (np.linspace if kind == 'lin' else np.geomspace)(start, stop, n)
    out.flags.writeable = False
    return out


def _refine(modal, name, f_best, h, lo, hi, rounds, pick):
    """Refine the extremum ``pick`` (np.argmax/argmin) of ``|name|`` around ``f_best`` (V, B)."""
    offsets = _grid('lin', -1.0, 1.0, 21)
    V, nb = f_best.shape
    value = None
    for _ in range(rounds):
        f = np.clip(f_best[..., None] + h[..., None] * offsets, lo[..., None], hi[..., None])
        mag = np.abs(modal.response(name, f.reshape(V, -1))).reshape(V, nb, -1)
        k = pick(mag, axis=-1)[..., None]
        f_best = np.take_along_axis(f, k, -1)[..., 0]
        value = np.take_along_axis(mag, k, -1)[..., 0]
        h = h / 10.0
    return f_best, value


def resonance_peaks(modal: Modal, bands_hz, grid=80, refinements=2):
    """Peak ``|G_d|`` (dB) and its frequency (Hz) per plant and band: ``(V, 3)`` each."""
    lo, hi = bands_hz[..., 0], bands_hz[..., 1]
    V, nb = lo.shape
    u = _grid('lin', 0.0, 1.0, grid)
    f = lo[..., None] + (hi - lo)[..., None] * u
    # candidates where a sharp peak may hide: the two least damped poles in each band
    poles = modal.pole_frequencies_hz()[:, None, :]  # (V, 1, N)
    inside = (poles >= lo[..., None]) & (poles <= hi[..., None])
    radius = np.where(inside, np.abs(modal.lam)[:, None, :], -1.0)
    top = np.argsort(radius, axis=-1)[..., -2:]
    cand = np.take_along_axis(np.broadcast_to(poles, radius.shape), top, -1)
    cand = np.where(np.take_along_axis(inside, top, -1), cand, lo[..., None])
    f = np.concatenate([f, cand], axis=-1)
    mag = np.abs(modal.response('G_d', f.reshape(V, -1))).reshape(V, nb, -1)
    k = np.argmax(mag, axis=-1)[..., None]
    f_best = np.take_along_axis(f, k, -1)[..., 0]
    best = np.take_along_axis(mag, k, -1)[..., 0]
    h = (hi - lo) / (grid - 1)
    if refinements:
        f_ref, ref = _refine(modal, 'G_d', f_best, h, lo, hi, refinements, np.argmax)
        better = ref > best
        f_best, best = np.where(better, f_ref, f_best), np.where(better, ref, best)
    with np.errstate(divide='ignore'):
        return 20.0 * np.log10(best), f_best


def bandwidth(modal: Modal, grid=160, f_max_hz=50.0, rounds=2) -> np.ndarray:
    """First frequency (Hz) where ``|G_r|`` is 3 dB below ``|G_r(0)|``; NaN if none."""
    V = modal.lam.shape[0]
    level = THREE_DB * np.abs(modal.response('G_r', [0.0])[:, 0])
    f = _grid('log', 0.01, f_max_hz, grid)
    lo = np.full(V, math.nan)
    hi = np.full(V, math.nan)
    mag = np.abs(modal.response('G_r', f))
    below = mag < level[:, None]
    has = below.any(axis=1)
    k = np.argmax(below, axis=1)
    lo[has] = f[np.maximum(k[has] - 1, 0)]
    hi[has] = f[k[has]]
    first = has & (k == 0)
    for _ in range(rounds):
        fs = np.exp(_grid('lin', 0.0, 1.0, 17)[None, :] * np.log(hi / lo)[:, None]) * lo[:, None]
        fs = np.where(has[:, None], fs, 1.0)
        m = np.abs(modal.response('G_r', fs))
        b = m < level[:, None]
        j = np.argmax(b, axis=1)
        j = np.maximum(j, 1)
        lo = np.where(has, fs[np.arange(V), j - 1], lo)
        hi = np.where(has, fs[np.arange(V), j], hi)
    m_lo = np.abs(modal.response('G_r', np.where(has, lo, 1.0)[:, None]))[:, 0]
    m_hi = np.abs(modal.response('G_r', np.where(has, hi, 1.0)[:, None]))[:, 0]
    with np.errstate(all='ignore'):
        d0 = 20 * np.log10(m_lo / level)
        d1 = 20 * np.log10(np.maximum(m_hi, 1e-300) / level)
        frac = np.where(d0 != d1, d0 / (d0 - d1), 0.0)
        out = np.exp(np.log(lo) + np.clip(frac, 0.0, 1.0) * np.log(hi / lo))
    out = np.where(first, f[0], out)
    return np.where(has, out, math.nan)


def disk_margins(modal: Modal, bands_hz, grid=200, rounds=2):
    """
    Balanced disk margin at the plant input per plant: ``(α, gain margin dB, phase margin °)``.

    ``α = 1 / max |S − 1/2|`` over the grid (refined around the worst frequency); the margins
    of the disk follow as in ``control.disk_margins`` with skew 0: the loop gain may change by a
    factor in ``[(1 − α/2)/(1 + α/2), (1 + α/2)/(1 − α/2)]`` and the phase by
    ``±acos((1 + γ_min γ_max)/(γ_min + γ_max))``.
    """
    V = modal.lam.shape[0]
    nyquist = 0.5 / modal.dt
    f = _grid('log', 0.01, 0.98 * nyquist, grid)
    band_f = bands_hz[..., 0:1] + (bands_hz[..., 1:2] - bands_hz[..., 0:1]) * _grid(
        'lin', 0.0, 1.0, 15
    )
    f = np.concatenate([np.broadcast_to(f, (V, grid)), band_f.reshape(V, -1)], axis=1)
    dist = np.abs(modal.response('S', f) - 0.5)
    k = np.argmax(dist, axis=1)
    f_best = f[np.arange(V), k][:, None]
    worst = dist[np.arange(V), k]
    h = f_best * 0.06
    for _ in range(rounds):
        fs = np.clip(f_best + h * _grid('lin', -1.0, 1.0, 21)[None, :], 1e-3, 0.999 * nyquist)
        d = np.abs(modal.response('S', fs) - 0.5)
        j = np.argmax(d, axis=1)
        better = d[np.arange(V), j] > worst
        worst = np.where(better, d[np.arange(V), j], worst)
        f_best = np.where(better[:, None], fs[np.arange(V), j][:, None], f_best)
        h = h / 10.0
    alpha = 1.0 / worst
    with np.errstate(all='ignore'):
        g_min = (1 - 0.5 * alpha) / (1 + 0.5 * alpha)
        g_max = (1 + 0.5 * alpha) / (1 - 0.5 * alpha)
        gm = np.where(alpha < 2.0, 20 * np.log10(np.minimum(1 / g_min, g_max)), math.inf)
        c = (1 + g_min * g_max) / (g_min + g_max)
        pm = np.where(alpha < 2.0, np.degrees(np.arccos(np.clip(c, -1.0, 1.0))), 90.0)
    return alpha, gm, pm


def step_responses(A, B, C, D, n_samples, block=64, inputs=(0, 2), outputs=(0, 3)):
    """
    Unit-step responses from rest of every (input, output) pair at samples ``0..n−1``.

    Returns an array ``(V, n_samples, len(outputs), len(inputs))``.  Exact up to rounding: the
    input-augmented loop ``ζ = [z; w]``, ``ζ⁺ = Ā ζ``, is advanced by ``Ā^K`` between blocks
    and read out inside a block through the rows ``c Ā^m``.
    """
    V, N = A.shape[0], A.shape[-1]
    ni = len(inputs)
    Aa = np.zeros((V, N + ni, N + ni))
    Aa[:, :N, :N] = A
    Aa[:, :N, N:] = B[:, :, list(inputs)]
    Aa[:, N:, N:] = np.eye(ni)
    rows = np.concatenate([C[:, list(outputs), :], D[:, list(outputs)][:, :, list(inputs)]], -1)
    start = np.zeros((V, N + ni, ni))
    start[:, N:, :] = np.eye(ni)
    return block_outputs(Aa, rows, start, n_samples, block)


def saturating_loop(plant_d, controller, E):
    """
    Return the loop with the command as a separate input (one plant: no variant axis).

    ``z⁺ = A_0 z + b_s u_out + B_0 w``, ``u = K z + D_u w``, ``u_out = clip(u, ±T_max)``.

    ``controller`` is :meth:`Scheme.linear_form` (the observer path ``E u`` closed with the
    unclipped ``u``); the scheme's engine feeds its observer the *clipped* command, so the
    ``E`` path is opened again here.  With ``u_out = u`` the loop is :func:`assemble`'s.
    """
    Ad, bu, bd, Cp, dy = plant_d
    A_l, B_l, C_l, D_l = controller
    A_c = A_l - np.outer(E, C_l)
    B_c = B_l - np.outer(E, D_l)
    n = A_c.shape[0]
    N = 9 + n
    Dy, Dr = D_l[:3], D_l[3:]
    By, Br = B_c[:, :3], B_c[:, 3:]
    A0 = np.zeros((N, N))
    A0[:9, :9] = Ad
    A0[9:, :9] = By @ Cp
    A0[9:, 9:] = A_c
    b_s = np.concatenate([bu, E])
    K = np.concatenate([Dy @ Cp, C_l])
    B0 = np.zeros((N, 3))
    B0[:9, 2] = bd
    B0[9:, :2] = Br
    B0[9:, 2] = By @ dy
    D_u = np.array([Dr[0], Dr[1], Dy @ dy])
    return A0, b_s, K, B0, D_u


def saturated_run(sat, closed, w_steps, n, torque_max, block=64, quiet=10, max_stepped=1000):
    """
    ``(φ_m, u_out)`` at samples ``0..n−1`` of one run from rest with the command clipped.

    ``w_steps`` lists ``(k, w)``: the input ``w = [φ_des, φ̇_des, d]`` from sample ``k`` on.
    The loop is stepped sample by sample (with the clip) while the input changes or the
    command saturates, until it has stayed inside ±T_max for ``quiet`` samples; from there the
    linear response (block powers) is exact up to the next sample that would saturate, where
    stepping resumes.  A run that needs more than ``max_stepped`` clipped samples (a loop that
    rides the torque limit for a second or longer) is not measured: ``None`` is returned and
    the candidate's time-domain measures are NaN (a failure, never a number).
    """
    A, B, C, D = closed
    changes = sorted(w_steps)
    w = np.asarray(changes[-1][1], dtype=float)  # held once stepping has stopped
    phi = np.empty(n)
    u_out = np.empty(n)
    z = np.zeros(A.shape[0])
    k, stepped = 0, 0
    while k < n:
        k, steps, outcome = clipped_steps(sat, (C[0], D[0]), changes, z, k, n, torque_max,
                                          quiet, max_stepped - stepped, phi, u_out)
        stepped += steps
        if outcome == OVER_BUDGET:
            return None
        if outcome == ENDED:
            break
        rest = free_response(A, B, C, D, z, w, n - k, block)
        over = np.nonzero(np.abs(rest[:, 1]) >= torque_max)[0]
        stop = n - k if len(over) == 0 else int(over[0])
        phi[k: k + stop], u_out[k: k + stop] = rest[:stop, 0], rest[:stop, 1]
        if stop == n - k:
            break
        z = _advance(A, B @ w, z, stop)
        k += stop
    return phi, u_out


def _advance(A, bw, z, steps):
    """State after ``steps`` samples of ``z⁺ = A z + bw`` (augmented matrix power)."""
    N = A.shape[0]
    Aa = np.zeros((N + 1, N + 1))
    Aa[:N, :N] = A
    Aa[:N, N] = bw
    Aa[N, N] = 1.0
    return (np.linalg.matrix_power(Aa, steps) @ np.concatenate([z, [1.0]]))[:N]


def free_response(A, B, C, D, z0, w, n, block=64):
    """Return ``(φ_m, u)``, shape (n, 2), of the linear loop from ``z0`` with ``w`` held."""
    N = A.shape[0]
    Aa = np.zeros((1, N + 1, N + 1))
    Aa[0, :N, :N] = A
    Aa[0, :N, N] = B @ w
    Aa[0, N, N] = 1.0
    rows = np.concatenate([C[[0, 3]], (D[[0, 3]] @ w)[:, None]], axis=1)[None]
    start = np.concatenate([z0, [1.0]])[None, :, None]
    return block_outputs(Aa, rows, start, n, block)[0, :, :, 0]


def block_outputs(Aa, rows, start, n, block):
    """``rows Āᵏ start`` for k < n, by blocks: ``(V, n, outputs, columns of start)``."""
    V, m = Aa.shape[0], Aa.shape[-1]
    no, ni = rows.shape[1], start.shape[-1]
    rows_k = np.empty((V, block, no, m))  # rows Ā^k, k < block
    rows_k[:, 0] = rows
    for j in range(1, block):
        rows_k[:, j] = rows_k[:, j - 1] @ Aa
    P = np.linalg.matrix_power(Aa, block)
    J = -(-n // block)
    Z = np.empty((V, J, m, ni))
    Z[:, 0] = start
    for j in range(1, J):
        Z[:, j] = P @ Z[:, j - 1]
    Y = rows_k.reshape(V, block * no, m) @ Z.transpose(0, 2, 1, 3).reshape(V, m, J * ni)
    Y = Y.reshape(V, block, no, J, ni).transpose(0, 3, 1, 2, 4).reshape(V, J * block, no, ni)
    return Y[:, :n]


def _increments(signal):
    """``[(k, Δ)]`` where a piecewise-constant signal changes (from 0 before sample 0)."""
    d = np.diff(np.asarray(signal, dtype=float), prepend=0.0)
    return [(int(k), float(d[k])) for k in np.nonzero(d)[0]]


def shifted_sum(step, increments):
    """Response to a piecewise-constant input from a unit-step response along the last axis."""
    out = np.zeros_like(step)
    n = step.shape[-1]
    for k, delta in increments:
        out[..., k:] += delta * step[..., : n - k]
    return out


@dataclass(frozen=True)
class ScenarioRuns:
    """
    The SPEC §3 step and impulse from their event on, as the fast evaluation replays them.

    Attributes
    ----------
    amplitude : float
        Step of φ_des, rad.
    n_step, n_impulse : int
        Samples observed after each event.
    impulse : list of (k, ΔN·m)
        Where the disturbance changes (rectangular pulse: on, off).

    """

    amplitude: float
    n_step: int
    n_impulse: int
    impulse: tuple

    @classmethod
    def spec(cls, dt, settings: FastSettings) -> 'ScenarioRuns':
        step = step_scenario(dt=dt, observe=settings.step_observe_s)
        imp = impulse_scenario(dt=dt, observe=settings.impulse_observe_s,
                               **impulse_size(settings.impulse_torque_nm))
        k0 = int(round(imp.event_time / dt))
        return cls(
            step.amplitude,
            step.n_samples - int(round(step.event_time / dt)),
            imp.n_samples - k0,
            tuple(_increments(imp.disturbance[k0:])),
        )

    def input_steps(self, which):
        """``[(k, w)]`` of the step or impulse run (``w = [φ_des, φ̇_des, d]``)."""
        if which == 'step':
            return [(0, (self.amplitude, 0.0, 0.0))]
        level, out = 0.0, []
        for k, delta in self.impulse:
            level += delta
            out.append((k, (0.0, 0.0, level)))
        return out


def impulse_size(torque_nm: Optional[float]) -> dict:
    """``impulse_scenario`` keywords of an impulse of ``torque_nm`` (None: SPEC §3's)."""
    return {} if torque_nm is None else {'torque': float(torque_nm)}


__all__ = [
    'impulse_size',
    'MEASURES',
    'TIME_MEASURES',
    'FastSettings',
    'Modal',
    'PlantSet',
    'bandwidth',
    'disk_margins',
    'resonance_peaks',
    'ScenarioRuns',
    'block_outputs',
    'free_response',
    'saturated_run',
    'saturating_loop',
    'shifted_sum',
    'step_responses',
]
