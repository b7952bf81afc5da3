#!/usr/bin/env python3
"""
Study: the identification accuracy an excitation spectrum allows (docs/IDENTIFY.md).

The time-domain maximum-likelihood estimate of ``identify`` (whitened output error
``y − G_θ u`` of the recorded command) has the Fisher information

    F = Σ_k (2/N) |U_k|² Re(∂G_kᴴ W² ∂G_k)

over the DFT lines ``k`` of the record (``W`` the inverse noise σ of each IMU signal, ``∂G_k``
the model response's derivative in the log-parameters at line ``k``).  In closed loop
``U_k = T_ur,k R_k + U_noise,k``: the excitation's share through the loop and the sensor
noise fed back by the controller.  Both are measured here from two recordings of the
project's simulator (noise-free with a wide flat multisine; noisy without excitation), so the
information of any excitation power profile is a sum over its lines, and ``F⁻¹`` predicts the
standard deviation of every parameter (the Cramér–Rao bound).  The prediction is checked
against the Jacobian of ``identify``'s own projected residuals on a recording with that
excitation.

Prints, for the moved test plant of docs/IDENTIFY.md balanced by PD+, at 3 N·m RMS, 60 s:
the flat default, the best band-shaped profiles (a low band, the mode band, the rest) and the
line-by-line optimal designs for given targets, which only the true plant can give.

Run ``python -m tools.excitation_design [--scheme NAME] [--check]``.
"""

from __future__ import annotations

import argparse
import math

from flexbalance.analysis.plant_identification import ENTRIES
from flexbalance.simulation.excitation import ExcitationSettings, RAMP_S
import numpy as np

RMS_NM = 3.0  # the goal's excitation RMS, N·m
DURATION_S = 60.0  # the goal's recording length, s
START_S = ExcitationSettings().start_s  # excitation start after the first sample, s
NEEDED_SIGMA = 0.018  # I_CoG σ at which 48 of 48 recordings are likely within its 5 % goal
#: relative goals of the identification (docs/IDENTIFY.md), in the order of ``ENTRIES``
GOALS = (0.01, 0.03, 0.03, 0.25, 0.5, 0.5, 0.01, 0.03, 0.03, 0.25, 0.5, 0.5,
         0.03, 0.05, 0.05, 0.10)


def moved_plant():
    """Return the test plant of docs/IDENTIFY.md: every parameter off nominal at once."""
    from flexbalance.model import nominal_parameters

    return nominal_parameters().replace(
        resonance_freqs_hz=(10.2, 13.5, 15.9),
        antiresonance_freqs_hz=(11.3, 14.4, 16.9),
        resonance_damping=(0.02, 0.01, 0.015),
        antiresonance_damping=(0.012, 0.02, 0.02),
        length=0.95, mass=64.0, inertia_cog=9.5, actuator_time_constant=0.03,
    )


def scaled(plant, entry, factor):
    """Return ``plant`` with one entry (field, index or None) multiplied by ``factor``."""
    name, i = entry
    if i is None:
        return plant.replace(**{name: getattr(plant, name) * factor})
    values = list(getattr(plant, name))
    values[i] *= factor
    return plant.replace(**{name: tuple(values)})


def shaped_multisine(power, n, dt, seed=0):
    """
    Return a random-phase multisine with ``power`` (mean square per DFT line, N·m²).

    Parameters
    ----------
    power : ndarray, shape (n // 2 + 1,)
        Relative mean-square torque of each line (zero: not excited).
    n : int
        Samples.
    dt : float
        Sample period, s.
    seed : int
        Seed of the phases.

    Returns
    -------
    ndarray, shape (n,)
        The torque, faded in and out over ``RAMP_S``, scaled to ``RMS_NM``, N·m.

    """
    rng = np.random.default_rng(seed)
    on = power > 0
    spectrum = np.zeros(len(power), dtype=complex)
    spectrum[on] = np.sqrt(power[on]) * np.exp(2j * np.pi * rng.random(int(on.sum())))
    signal = np.fft.irfft(spectrum, n)
    m = int(round(RAMP_S / dt))
    edge = 0.5 - 0.5 * np.cos(np.pi * np.arange(m) / m)
    signal[:m] *= edge
    signal[n - m:] *= edge[::-1]
    return signal * RMS_NM / math.sqrt(np.mean(signal**2))


def record(plant, excitation, scheme_name='pd_plus', seed=1, ideal_sensor=False):
    """
    Record the closed loop with ``excitation`` added from ``START_S``: (y, u, excitation).

    The scheme is designed on the nominal plant (the identification experiment's start).
    """
    from flexbalance.model import nominal_parameters
    from flexbalance.schemes import make_scheme
    from flexbalance.simulation import simulate
    from flexbalance.simulation.excitation import ExcitedScheme

    start = int(round(START_S / plant.sample_period))
    n = start + len(excitation) + 500
    torque = np.zeros(n)
    torque[start:start + len(excitation)] = excitation

    class Recorded:
        def at(self, k):
            return torque[k] if k < n else 0.0

    scheme = ExcitedScheme(make_scheme(scheme_name, nominal_parameters()), Recorded(),
                           plant.torque_max)
    res = simulate(plant, scheme, n_samples=n, seed=seed, ideal_sensor=ideal_sensor)
    return res.y, res.u, torque


def noise_sigma(plant):
    """Return each IMU signal's white-noise σ, quantisation included."""
    return np.sqrt(np.asarray(plant.imu.noise_variance) + plant.imu.quantisation_variance)


def jacobian_sigma(plant, y, u, excitation, step=1e-6):
    """
    Return the relative σ of every entry from ``identify``'s projected residuals at ``plant``.

    The Jacobian by finite differences in the log-parameters, the residuals whitened by the
    true noise: ``σ = sqrt(diag((JᵀJ)⁻¹))``.
    """
    from flexbalance.analysis.plant_identification import SegmentedOutputError

    active = np.nonzero(np.abs(excitation) > 0)[0]
    span = slice(active[0], active[-1] + 1)
    output_error = SegmentedOutputError(y[span], u[span], plant.sample_period,
                                        noise_sigma(plant))
    free = ENTRIES
    r0 = output_error(plant)
    J = np.empty((len(r0), len(free)))
    for j, entry in enumerate(free):
        J[:, j] = (output_error(scaled(plant, entry, math.exp(step))) - r0) / step
    return np.sqrt(np.diag(np.linalg.inv(J.T @ J)))


class FisherDesign:
    """
    The Fisher information of the identification as a sum over the excitation's lines.

    Parameters
    ----------
    plant : PlantParameters
        The true plant (the information is local to it).
    scheme_name : str
        The balancing scheme, designed on the nominal plant.
    seed : int
        Noise seed of the noise-only recording.

    """

    def __init__(self, plant, scheme_name='pd_plus', seed=1):
        from flexbalance.analysis.plant_identification import model_response

        dt = plant.sample_period
        self.n = int(round(DURATION_S / dt))
        self.frequency_hz = np.fft.rfftfreq(self.n, dt)
        span = slice(int(round(START_S / dt)), int(round(START_S / dt)) + self.n)
        wide = (self.frequency_hz >= 0.05) & (self.frequency_hz <= 40.0)
        y, u, r = record(plant, shaped_multisine(wide * 1.0, self.n, dt), scheme_name,
                         ideal_sensor=True)
        U, R = np.fft.rfft(u[span]), np.fft.rfft(r[span])
        self.loop_gain = np.where(wide, U / np.where(wide, R, 1.0), 0.0)  # T_ur at each line
        y, u, r = record(plant, np.zeros(self.n), scheme_name, seed=seed)
        noise_power = np.abs(np.fft.rfft(u[span])) ** 2
        noise_power[0] = 0.0
        free = ENTRIES
        f = self.frequency_hz[1:]
        G0 = model_response(plant, f, dt)
        dG = np.empty(G0.shape + (len(free),), dtype=complex)
        step = 1e-6  # of the log-parameters
        for j, entry in enumerate(free):
            dG[:, :, j] = (model_response(scaled(plant, entry, math.exp(step)), f, dt)
                           - G0) / step
        dG /= noise_sigma(plant)[None, :, None]
        self.line_information = np.zeros((len(self.frequency_hz), len(free), len(free)))
        self.line_information[1:] = np.real(np.einsum('fsi,fsj->fij', dG.conj(), dG))
        self.noise_information = (2.0 / self.n) * np.einsum(
            'f,fij->ij', noise_power, self.line_information)
        # information per N·m² of mean-square excitation on each line: a line of mean square p
        # has |R_k|² = p N² / 2
        self.line_information *= (self.n * np.abs(self.loop_gain) ** 2)[:, None, None]

    def band(self, f_min, f_max):
        """Return the mask of the lines in ``[f_min, f_max]`` Hz."""
        return (self.frequency_hz >= f_min) & (self.frequency_hz <= f_max)

    def flat(self, f_min=0.3, f_max=20.0):
        """Return the flat profile on ``[f_min, f_max]`` at ``RMS_NM`` (mean square per line)."""
        p = self.band(f_min, f_max) * 1.0
        return p * RMS_NM**2 / p.sum()

    def shares(self, bands):
        """
        Return a profile flat within each band with the given share of the power.

        Parameters
        ----------
        bands : list of ((f_lo, f_hi), share)
            The first band containing a line decides its share; the shares sum to 1.

        """
        p = np.zeros(len(self.frequency_hz))
        taken = np.zeros(len(p), dtype=bool)
        for (lo, hi), share in bands:
            mask = self.band(lo, hi) & ~taken
            p[mask] = share / mask.sum()
            taken |= mask
        return p * RMS_NM**2

    def sigma(self, power, duration_factor=1.0):
        """
        Return the predicted relative σ of every entry for a profile (N·m² per line).

        ``duration_factor`` scales the recording's length (the information of both the
        excitation and the fed-back noise grows with it).
        """
        F = np.einsum('f,fij->ij', power, self.line_information) + self.noise_information
        return np.sqrt(np.diag(np.linalg.inv(F * duration_factor)))

    def needed(self, power, entry, sigma):
        """
        Return the RMS factor and the duration factor that bring ``entry``'s σ to ``sigma``.

        Each by bisection on a log scale, the other kept at the goal's value.
        """
        out = []
        for scale in ('rms', 'duration'):
            lo, hi = 1.0, 100.0
            for _ in range(60):
                mid = math.sqrt(lo * hi)
                s = (self.sigma(power * mid**2) if scale == 'rms'
                     else self.sigma(power, mid))[entry]
                lo, hi = (mid, hi) if s > sigma else (lo, mid)
            out.append(hi)
        return tuple(out)

    def optimal(self, targets, f_min=0.3, f_max=20.0, floor=0.05, iterations=400):
        """
        Return the line-by-line profile that best meets per-entry σ targets.

        A multiplicative design algorithm on the weighted A-criterion ``Σ w_i var_i/t_i²``,
        the weights raised on the entries above their targets (a minimax by reweighting);
        every line of the band keeps at least ``floor`` times the flat power.
        """
        on = self.band(f_min, f_max)
        base = self.flat(f_min, f_max)
        p = base.copy()
        targets = np.asarray(targets, dtype=float)
        weights = np.ones(len(targets))
        for _ in range(iterations):
            F = np.einsum('f,fij->ij', p, self.line_information) + self.noise_information
            Fi = np.linalg.inv(F)
            weights *= (np.diag(Fi) / targets**2) ** 0.3
            weights /= weights.sum()
            A = Fi @ np.diag(weights / targets**2) @ Fi
            gain = np.where(on, np.einsum('fij,ij->f', self.line_information, A), 0.0)
            p = np.maximum(p * np.sqrt(gain / (p @ gain) * RMS_NM**2), floor * base)
            p *= RMS_NM**2 / p.sum()
        return p


def _row(name, sigma):
    s = 100 * np.asarray(sigma)
    return (f'{name:44s} I_CoG {s[14]:5.2f}  ζ_p {s[3]:4.1f}/{s[4]:4.1f}/{s[5]:4.1f}  '
            f'ζ_z {s[9]:4.1f}/{s[10]:4.1f}/{s[11]:4.1f}  l {s[12]:.2f}  m {s[13]:.2f}  '
            f'T {s[15]:.2f}  worst σ/goal {np.max(np.asarray(sigma) / GOALS):.2f}')


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--scheme', default='pd_plus', help='balancing scheme')
    parser.add_argument('--check', action='store_true',
                        help="also check each prediction on identify's own Jacobian")
    args = parser.parse_args(argv)
    plant = moved_plant()
    design = FisherDesign(plant, args.scheme)
    print(f'predicted σ, % (moved plant, {args.scheme}, {RMS_NM:g} N·m RMS, {DURATION_S:g} s)')
    candidates = {
        'flat 0.3-20 Hz (default)': design.flat(),
        'flat 0.05-20 Hz': design.flat(0.05, 20.0),
        'flat 0.3-25 Hz': design.flat(0.3, 25.0),
        '0.3-1.2 Hz 15 %, 9.5-17.5 Hz 80 %, rest 5 %':
            design.shares([((0.3, 1.2), 0.15), ((9.5, 17.5), 0.80), ((0.3, 20.0), 0.05)]),
        '0.3-1.2 Hz 35 %, 9.5-17.5 Hz 60 %, rest 5 %':
            design.shares([((0.3, 1.2), 0.35), ((9.5, 17.5), 0.60), ((0.3, 20.0), 0.05)]),
        '0.3-1.2 Hz 55 %, 9.5-17.5 Hz 40 %, rest 5 %':
            design.shares([((0.3, 1.2), 0.55), ((9.5, 17.5), 0.40), ((0.3, 20.0), 0.05)]),
    }
    for target in (0.03, 0.02):
        targets = np.asarray(GOALS) / 3
        targets[14] = target
        targets[[3, 9]] = 0.08
        targets[[5, 11]] = 0.12
        candidates[f'line-optimal at the true plant, I_CoG {100 * target:g} %'] = (
            design.optimal(targets))
    only = np.full(len(GOALS), 10.0)
    only[14] = 1e-3
    candidates['line-optimal for I_CoG alone'] = design.optimal(only, floor=5e-4,
                                                                iterations=1500)
    icog = [nm for nm, _ in ENTRIES].index('inertia_cog')
    for name, power in candidates.items():
        print(_row(name, design.sigma(power)))
        rms, duration = design.needed(power, icog, NEEDED_SIGMA)
        print(f'{"":44s} I_CoG σ {100 * NEEDED_SIGMA:g} % needs {rms * RMS_NM:.1f} N·m RMS '
              f'(at {DURATION_S:g} s) or {duration * DURATION_S:.0f} s (at {RMS_NM:g} N·m)')
        if args.check:
            excitation = shaped_multisine(power, design.n, plant.sample_period)
            y, u, r = record(plant, excitation, args.scheme, seed=3)
            print(_row('  the same from the Jacobian of one recording',
                       jacobian_sigma(plant, y, u, r)))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
