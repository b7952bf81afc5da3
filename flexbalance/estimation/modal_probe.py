"""
Closed-loop identification of the structural modes with a probe torque.

The controller adds a small known periodic torque ``p`` (a multisine) to its command and
estimates the *open-loop* frequency response ``G = u → a_m`` of the plant from its own signals,
then fits the structural poles to it.  Per raw sample (period ``T_s``) of ``a`` (the scheme's
``s·a_m``) and ``u`` (the command sent, probe included)::

    boxcar decimation by R of a and u                      rate f_d = 1/(R T_s)
    every H decimated samples (one frame), on the last N:
        A, U, P = rfft(hann · a), rfft(hann · u), rfft(hann · p)   at the probe lines
        averages of A P̄, U P̄, |A|², |U|², A Ū   (running mean over the first 1/α frames,
                                                 then exponential with weight α)
        G = S_ap / S_up     open-loop response: the loop cancels (p is uncorrelated with the
                            disturbance and the noise)
        σ_G² = E|N|² S_pp / (n_eff |S_up|²)    N = A − G U, the open-loop part of a (the
                            disturbance response without the loop: G − Ĝ = S_Np / S_up)

The probe has its lines on every ``line_spacing``-th bin of the N-point window over
``band_hz``, Schroeder phases (crest factor ≈ 2), period N R samples; with a Hann window and
lines two bins apart every line is measured free of its neighbours.  A frame whose residual
``|N|²`` is far above its level so far is left out (a transient); if it stays so, the plant has
changed and the average restarts (``change_threshold``).

Modal fit, on ``h = G / G_rigid`` (``G_rigid``: the known part of the plant without its
structure, actuator lag and rigid pendulum; it leaves the product of the structural elements),
weighted by ``1/σ``: the model is ``Σ_i r_i/(s − p_i) + c₀ + c₁ s + c₂ s²`` (poles at damping
``damping``, residues and background by linear least squares), and the profile
``J(p) = min_r,c Σ |w (h − model)|²`` is searched over a log grid of the search band:

1. greedy pursuit: the pole that lowers J most, then the next given the first, …
   (``candidates`` poles, ``min_separation`` apart);
2. assignment: the order-keeping choice of one candidate per mode inside the mode's range
   (``initial ± max_deviation``) with the largest total ΔJ;
3. refinement: each mode's pole on a fine local grid with the others fixed (two cycles),
   parabolic interpolation; the curvature of J gives the 1-σ frequency uncertainty
   ``σ_f = sqrt(2 / J'')`` (J is a χ² statistic: ``w = 1/σ_G``).

A mode is *confident* when its pole explains ``ΔJ ≥ detection`` with ``σ_f/f ≤
sigma_confident`` in ``persist`` agreeing frames (it stays confident down to ``detection/2``
and ``1.5 sigma_confident``), and every mode below it is confident (the order anchors the
assignment).  A confident estimate becomes the mode's target; the published estimate slews to
it at ``max_rate``.

Why a probe: in the closed-loop spectrum of a_m the weakest mode barely stands over the IMU
noise with broadband disturbances of the size the tests use (docs/ADAPTIVE_NOTCH.md), and
closed-loop peaks are pulled by the loop; the ratio of two cross spectra with a known input
is the open-loop response whatever the loop does, so the damping stays on while the modes are
measured.

Per-sample cost: two additions, a counter and a table lookup; each frame's analysis runs in
bounded stages (:meth:`ModalProbeTracker.work`, one per call): spectra | response and weights |
``candidates`` pursuit profiles | six refinement profiles, then confidence and adoption.
"""

from __future__ import annotations

import math
from typing import Callable, Optional

import numpy as np

try:  # numpy's private QR steps (numpy 2), for orthonormal_columns; tested against its qr
    from numpy.linalg import _umath_linalg
    from numpy.linalg._linalg import _raise_linalgerror_qr
except ImportError:  # another numpy (Ubuntu's 1.26): its public qr
    _umath_linalg = None

from .probe import probe_lines, probe_table, ProbeSettings, TrackerError
from .staged import StagedWork

GRID_PARTS = 2  # the pursuit's profile over the search grid is computed in this many stages


def orthonormal_columns(matrix):
    """
    Return ``Q`` of the reduced QR factorisation of a complex ``matrix``, as numpy.linalg.qr.

    numpy.linalg.qr's own steps (LAPACK ``zgeqrf``, then ``zungqr``, through numpy's private
    gufuncs, with its error handling) without its checks and conversions and without the
    ``R`` it builds (not used here): the same numbers, at a third of the cost for the small
    fits of a frame; non-finite entries give what numpy.linalg.qr gives.
    """
    if _umath_linalg is None:  # another numpy
        return np.linalg.qr(np.asarray(matrix, dtype=complex))[0]
    a = np.array(matrix, dtype=complex)  # a copy: LAPACK overwrites it with the reflectors
    with np.errstate(
        call=_raise_linalgerror_qr, invalid='call', over='ignore', divide='ignore',
        under='ignore'
    ):
        tau = _umath_linalg.qr_r_raw(a, signature='D->D')
        return _umath_linalg.qr_reduced(a, tau, signature='DD->D')


class ModalProbeTracker(StagedWork):
    """
    Identifies ``len(initial_hz)`` structural modes (Hz) online with a probe torque.

    Parameters
    ----------
    initial_hz : sequence of float, increasing
        Initial (nominal) frequencies, Hz; the centre of each mode's search range.
    dt : float
        Raw sample period T_s, s.
    known_factor : callable, optional
        ``f(s) -> complex array``: the known, smooth part of ``u → a`` at ``s = jω`` (rad/s),
        divided out before the fit (default 1).
    settings : ProbeSettings, optional

    Notes
    -----
    Per raw sample: add :attr:`excitation` to the command, then :meth:`push` the sample of
    ``a`` and the command sent, and call :meth:`work` when time allows (the scheme calls it
    on every sample while :meth:`push` reports pending work).

    """

    def __init__(
        self,
        initial_hz,
        dt: float,
        known_factor: Optional[Callable] = None,
        settings: ProbeSettings | None = None,
    ):
        self.settings = s = settings or ProbeSettings()
        f0 = np.asarray(initial_hz, dtype=float).reshape(-1)
        if f0.size == 0 or not np.all(np.isfinite(f0)) or np.any(f0 <= 0) or np.any(
            np.diff(f0) <= 0
        ):
            raise TrackerError(
                f'initial_hz: expected increasing positive frequencies, got {initial_hz!r}'
            )
        if not (dt > 0 and math.isfinite(dt)):
            raise TrackerError(f'dt: must be a positive number of seconds, got {dt!r}')
        self.initial_hz, self.dt = f0, float(dt)
        self._lo, self._hi = f0 * (1 - s.max_deviation), f0 * (1 + s.max_deviation)
        if s.candidates < len(f0):
            raise TrackerError(f'candidates: need ≥ {len(f0)} (one per mode)')
        self._lines = probe_lines(s, dt)
        self._table = probe_table(s, dt)
        bin_hz = 1.0 / (s.fft_size * s.decimation * dt)
        self.line_hz = self._lines * bin_hz
        if self.line_hz[0] > self._lo.min() or self.line_hz[-1] < self._hi.max():
            raise TrackerError(
                f'band_hz: the search ranges {self._lo.min():.2f}–{self._hi.max():.2f} Hz '
                f'need probe lines from {self.line_hz[0]:.2f} to {self.line_hz[-1]:.2f} Hz'
            )
        jw = 2j * math.pi * self.line_hz
        factor = np.ones(len(jw)) if known_factor is None else np.asarray(known_factor(jw))
        self._factor = factor.astype(complex)
        self._x = jw / (2 * math.pi * np.sqrt(f0[0] * f0[-1]))  # normalised s (conditioning)
        self._poly = np.column_stack([self._x**k for k in range(3)])
        self._grid = np.exp(
            np.arange(math.log(self._lo.min()), math.log(self._hi.max()), s.grid_step)
        )
        d, centre_hz = s.damping, math.sqrt(f0[0] * f0[-1])
        # a pole at f Hz: (−D + j√(1−D²)) f / √(1−D²), normalised like the lines' s
        self._pole_scale = (math.sqrt(1 - d * d), centre_hz, -d + 1j * math.sqrt(1 - d * d))
        half = int(round(s.refine_span / s.refine_step))
        self._refine_ratios = np.exp(s.refine_step * np.arange(-half, half + 1))
        cols = self._pole_columns(self._grid)
        self._grid_cols = [
            np.ascontiguousarray(c) for c in np.array_split(cols, GRID_PARTS, axis=1)
        ]
        n = np.arange(s.fft_size)
        self._window = 0.5 - 0.5 * np.cos(2 * math.pi * n / s.fft_size)
        p_dec = self._table.reshape(-1, s.decimation).mean(axis=1)
        ring = np.concatenate([p_dec, p_dec])
        # the probe's spectrum in every window position (the window ends on a hop multiple)
        self._probe_spec = {
            e: np.fft.rfft(self._window * ring[e: e + s.fft_size])[self._lines]
            for e in range(0, s.fft_size, s.hop)
        }
        self._max_step = s.max_rate * s.decimation * dt
        self._settle = int(math.ceil(s.settle_s / (s.decimation * dt)))
        self.reset()

    # ---- state ---------------------------------------------------------------------------
    def reset(self):
        """Restart: estimates at the initial frequencies, nothing confident, probe at phase 0."""
        s, m = self.settings, len(self.initial_hz)
        self.frequencies_hz = self.initial_hz.copy()  # published (slewed)
        self.target_hz = self.initial_hz.copy()
        self.measured_hz = np.full(m, math.nan)  # last fitted pole frequency per mode
        self.sigma_rel = np.full(m, math.inf)  # its relative 1-σ uncertainty
        self.detection = np.zeros(m)  # ΔJ its pole explains
        self.confident = np.zeros(m, dtype=bool)
        self._streak = [0] * m
        self.frames = 0
        self.fits = 0  # completed analyses (each ends in an adoption)
        self.revision = getattr(self, 'revision', 0) + 1
        self.excitation = float(self._table[0])
        self._k = 0  # raw sample index within the probe period
        self._acc_a = self._acc_u = 0.0
        self._count = 0
        n2 = 2 * s.fft_size
        self._ring_a, self._ring_u = np.zeros(n2), np.zeros(n2)
        self._pos = 0  # next write position in the doubled rings
        self._n_dec = 0  # decimated samples since reset
        self._avg = None
        self._e_ref = None
        self._loud = 0
        self.transients_skipped = 0
        self.changes = 0  # plant changes detected (each restarts the average)
        self.change_stat = math.nan
        self._job = None
        self._slewing = False

    @property
    def confidence(self) -> np.ndarray:
        """0..1 per mode: 1 at σ_f/f ≤ ½ sigma_confident, 0 from 1.5× (or without a pole)."""
        s = self.settings
        c = np.clip((1.5 - self.sigma_rel / s.sigma_confident), 0.0, 1.0)
        return np.where(self.detection >= 0.5 * s.detection, c, 0.0)

    @property
    def pending(self) -> bool:
        """Return True while a frame analysis waits for :meth:`work`."""
        return self._job is not None

    # ---- per sample ------------------------------------------------------------------------
    def push(self, a: float, u: float) -> bool:
        """
        Take one raw sample of ``a`` and of the command ``u`` sent (probe included).

        Advances :attr:`excitation` to the next sample's probe torque.  Non-finite samples are
        replaced by 0 (the probe goes on).  Returns :attr:`pending`.
        """
        if not (math.isfinite(a) and math.isfinite(u)):
            a = u = 0.0
        self._acc_a += a
        self._acc_u += u
        self._count += 1
        k = self._k + 1
        self._k = k = 0 if k == len(self._table) else k
        self.excitation = self._table[k]
        if self._count == self.settings.decimation:
            self._decimated()
        return self._job is not None

    def _decimated(self):
        s = self.settings
        r, n = s.decimation, s.fft_size
        p = self._pos
        va, vu = self._acc_a / r, self._acc_u / r
        self._ring_a[p] = self._ring_a[p + n] = va
        self._ring_u[p] = self._ring_u[p + n] = vu
        self._pos = (p + 1) % n
        self._acc_a = self._acc_u = 0.0
        self._count = 0
        self._n_dec += 1
        if self._n_dec % s.hop == 0 and self._n_dec - n >= self._settle:
            self._start_frame()
        if self._slewing:
            self._slew()

    def _start_frame(self):
        """Queue the analysis of the window that ends now (an unfinished one is dropped)."""
        n, q = self.settings.fft_size, self._pos
        # the window in time order, copied: the rings move on while the stages run
        a, u = self._ring_a[q: q + n].copy(), self._ring_u[q: q + n].copy()
        self._job = self._frame_job(a, u)

    # ---- a compiled sample loop's view ---------------------------------------------------------
    def loop_form(self):
        """
        Return what a compiled :meth:`push` needs that does not change while running.

        ``(table, decimation, fft_size, hop, settle, max_step)``: the probe's samples (N·m),
        R, N, H, the decimated samples of the probe's start-up and the slew limit per decimated
        sample (relative).
        """
        s = self.settings
        return self._table, s.decimation, s.fft_size, s.hop, self._settle, self._max_step

    def loop_state(self):
        """
        Return the state :meth:`push` advances, for a compiled sample loop.

        ``(floats, ints, ring_a, ring_u, frequencies_hz, target_hz)``: ``[Σa, Σu, excitation]``
        of the decimation, ``[probe index, samples in the decimation, ring position, decimated
        samples, slewing, revision, analysis pending]``, the doubled rings of the decimated
        ``a`` and ``u``, the published and the target estimates (Hz).
        """
        floats = [self._acc_a, self._acc_u, float(self.excitation)]
        ints = [self._k, self._count, self._pos, self._n_dec, int(self._slewing), self.revision,
                int(self._job is not None)]
        return floats, ints, self._ring_a, self._ring_u, self.frequencies_hz, self.target_hz

    def set_loop_state(self, floats, ints, ring_a, ring_u, frequencies_hz, frame_due=False):
        """
        Take the state a compiled sample loop advanced (the layout of :meth:`loop_state`).

        ``frame_due``: the loop's last sample completed a window, whose analysis is queued as
        :meth:`push` queues it.  Rings given as None are left as they are.
        """
        self._acc_a, self._acc_u, self.excitation = floats
        self._k, self._count, self._pos, self._n_dec, slewing, self.revision = ints[:6]
        self._slewing = bool(slewing)
        if ring_a is not None:
            self._ring_a[:] = ring_a
            self._ring_u[:] = ring_u
        self.frequencies_hz[:] = frequencies_hz
        if frame_due:
            self._start_frame()

    def process(self, a, u):
        """
        Feed whole records (``u`` must carry this tracker's :attr:`excitation` from reset on).

        Runs all work; returns the published estimates after every decimated sample (M, modes).
        """
        out = []
        r = self.settings.decimation
        a, u = np.asarray(a, float).ravel(), np.asarray(u, float).ravel()
        for k, (ak, uk) in enumerate(zip(a.tolist(), u.tolist())):
            self.push(ak, uk)
            while self.work():
                pass
            if (k + 1) % r == 0:
                out.append(self.frequencies_hz.copy())
        return np.array(out).reshape(-1, len(self.initial_hz))

    def _slew(self):
        t, f = self.target_hz.tolist(), self.frequencies_hz.tolist()
        if t == f:
            self._slewing = False
            return
        ms = self._max_step
        for i, (fi, ti) in enumerate(zip(f, t)):
            step = ms * fi
            f[i] = fi + min(max(ti - fi, -step), step)
        self.frequencies_hz[:] = f
        self.revision += 1

    # ---- frame analysis --------------------------------------------------------------------
    def _frame_job(self, a, u):
        """One frame's analysis as a generator, one bounded stage per ``next()``."""
        s = self.settings
        n = s.fft_size
        A = np.fft.rfft(self._window * a)[self._lines]
        U = np.fft.rfft(self._window * u)[self._lines]
        P = self._probe_spec[(self._n_dec - n) % n]
        yield
        self._accumulate(A, U, P)
        if self._avg is None or self.frames < s.min_frames:
            return
        if s.probe_rms == 0:
            self._adopt(None, None, None)  # nothing to measure: no mode is confident
            return
        yield
        h, w = self._response()
        hw = h * w
        yield
        grid_w = [cols * w[:, None] for cols in self._grid_cols]  # weighted once per frame
        found, gains = [], []
        for _ in range(s.candidates):
            basis = self._basis(hw, w, found)
            parts = []
            for cols in grid_w:  # the grid in parts: one profile part per stage
                parts.append(self._profile(basis, cols))
                yield
            J0, J = basis[3], np.concatenate(parts)
            for f in found:
                J[np.abs(np.log(self._grid / f)) < s.min_separation] = np.inf
            k = int(np.argmin(J))
            if not math.isfinite(J[k]):
                break
            found.append(float(self._grid[k]))
            gains.append(J0 - float(J[k]))
        fr = self._assign(found, gains)
        if fr is None:
            self._adopt(None, None, None)
            return
        sig, dJ = [math.inf] * len(fr), [0.0] * len(fr)
        for _cycle in range(2):
            for i in range(len(fr)):
                fr[i], sig[i], dJ[i] = self._refine(hw, w, fr, i)
                yield
        self._adopt(np.array(fr), np.array(sig), np.array(dJ))

    def _accumulate(self, A, U, P):
        s = self.settings
        if self._avg is not None and self.frames >= s.min_frames and s.probe_rms > 0:
            # plant change: the frame's residual from the averaged response G (invariant to
            # the controller) at its worst lines, against the residual level seen so far
            e = np.abs(A - self._avg[0] / self._avg[1] * U) ** 2
            if self._e_ref is None:
                self._e_ref, self._e_count = e, 1
            else:
                stat = float(np.mean(np.sort(e / self._e_ref)[-4:]))
                self.change_stat = stat
                limit = s.change_threshold * (0.5 if self._loud else 1.0)  # hysteresis
                if self._e_count >= 6 and stat > limit:
                    # a transient (impulse, step: it leaves the window after N/H frames) or a
                    # plant change (it stays): the frame is left out of the average
                    self._loud += 1
                    self.transients_skipped += 1
                    if self._loud == 1:
                        self._loud_first = stat
                    elif self._loud > s.fft_size // s.hop and stat >= 0.5 * self._loud_first:
                        self._restart()  # not decaying like a transient's ringing
                    return
                self._loud = 0
                self._e_count += 1
                self._e_ref += (e - self._e_ref) / min(self._e_count, 20)
        a = max(1.0 / (self.frames + 1), self.settings.averaging)
        cp = np.conj(P)
        new = (A * cp, U * cp, np.abs(A) ** 2, np.abs(U) ** 2, np.abs(P) ** 2, A * np.conj(U))
        if self._avg is None:
            self._avg = [np.array(x) for x in new] + [1.0, 1.0]  # + Σw, Σw² (normalised)
        else:
            for acc, x in zip(self._avg[:6], new):
                acc *= 1.0 - a
                acc += a * x
            self._avg[6] = (1 - a) * self._avg[6] + a
            self._avg[7] = (1 - a) ** 2 * self._avg[7] + a * a
        self.frames += 1

    def _restart(self):
        """Forget the average after a plant change (its windows are already past the change)."""
        self._avg = self._e_ref = None
        self.frames = 0
        self._loud = 0
        self.confident[:] = False
        self._streak = [0] * len(self.initial_hz)
        self.changes += 1
        self.fits += 1  # an outcome: the caller learns at once that nothing is confident

    def _response(self):
        """
        Return ``h = G/G_rigid`` at the lines and the fit weights ``1/σ_h``.

        ``G − Ĝ = S_Np / S_up`` with ``N = A − G U`` the open-loop part of a (the disturbance
        response without the loop), so ``σ_G² = E|N|² S_pp / (n_eff |S_up|²)``; ``E|N|²`` from
        the averaged second moments.
        """
        sap, sup, saa, suu, spp, sau, ws, w2 = self._avg
        g = sap / sup
        var_n = np.maximum(saa - 2 * np.real(np.conj(g) * sau) + np.abs(g) ** 2 * suu, 0.0)
        # effective number of independent frames: Kish's (Σw)²/Σw², halved for the 75 %
        # overlap of Hann windows
        n_eff = max(0.5 * ws * ws / w2, 1.0)
        sigma_g = np.sqrt(var_n * spp / n_eff) / np.abs(sup)
        h = g / self._factor
        # a floor of 1 % of |h|: no line is trusted more than that (model error)
        return h, 1.0 / (np.maximum(sigma_g / np.abs(self._factor), 0.01 * np.abs(h)) + 1e-300)

    def _pole_columns(self, f_hz):
        damped, centre_hz, direction = self._pole_scale
        wn = np.asarray(f_hz, dtype=float) / damped / centre_hz
        p = direction * wn
        return 1.0 / (self._x[:, None] - p[None, :])

    def _basis(self, hw, w, fixed_hz):
        """
        Return ``(q, qᴴ, r₀, J₀)`` of the weighted fit with the poles ``fixed_hz`` only.

        ``q``: an orthonormal basis of the weighted pole and background columns; ``r₀``: the
        residual of the weighted response ``hw`` off it; ``J₀ = |r₀|²``.  Shared by every
        candidate column profiled against the same fixed poles.
        """
        cols = [self._pole_columns(fixed_hz)] if fixed_hz else []
        B = np.hstack(cols + [self._poly]) * w[:, None]
        q = orthonormal_columns(B)
        qh = q.conj().T
        r0 = hw - q @ (qh @ hw)
        return q, qh, r0, float(np.vdot(r0, r0).real)

    @staticmethod
    def _profile(basis, cand_w):
        """Return J with each weighted candidate column ``cand_w`` added to ``basis``'s fit."""
        q, qh, r0, j0 = basis
        c = cand_w - q @ (qh @ cand_w)
        gain = np.abs(c.conj().T @ r0) ** 2 / np.maximum(np.sum(np.abs(c) ** 2, 0), 1e-300)
        return j0 - gain

    def _assign(self, found, gains):
        """Order-keeping choice of one candidate per mode within its range, largest Σ ΔJ."""
        m, sep = len(self.initial_hz), 1.0 + self.settings.min_separation
        order = np.argsort(found)
        f = [found[i] for i in order]
        g = [gains[i] for i in order]
        best, best_score = None, -math.inf

        def search(i, start, chosen, score):
            nonlocal best, best_score
            if i == m:
                if score > best_score:
                    best, best_score = list(chosen), score
                return
            for j in range(start, len(f)):
                if self._lo[i] <= f[j] <= self._hi[i] and (not chosen or f[j] >= chosen[-1] * sep):
                    search(i + 1, j + 1, chosen + [f[j]], score + g[j])

        search(0, 0, [], 0.0)
        return best

    def _refine(self, hw, w, fr, i):
        """Mode ``i``'s pole on the fine grid between its neighbours: ``(f, σ_f/f, ΔJ)``."""
        s = self.settings
        sep = 1.0 + s.min_separation
        lo = max(self._lo[i], fr[i - 1] * sep if i > 0 else 0.0)
        hi = min(self._hi[i], fr[i + 1] / sep if i + 1 < len(fr) else math.inf)
        step = s.refine_step
        loc = fr[i] * self._refine_ratios
        loc = loc[(loc >= lo) & (loc <= hi)]
        if len(loc) < 3:
            return fr[i], math.inf, 0.0
        others = [f for j, f in enumerate(fr) if j != i]
        basis = self._basis(hw, w, others)
        j0, J = basis[3], self._profile(basis, self._pole_columns(loc) * w[:, None])
        k = int(np.argmin(J))
        if not 0 < k < len(loc) - 1:
            return float(loc[k]), math.inf, j0 - float(J[k])
        curv = J[k - 1] - 2 * J[k] + J[k + 1]
        delta = 0.5 * (J[k - 1] - J[k + 1]) / curv if curv > 0 else 0.0
        sigma = math.sqrt(2.0 / curv) * step if curv > 0 else math.inf
        return float(loc[k] * math.exp(delta * step)), sigma, j0 - float(J[k])

    def _adopt(self, fr, sig, dJ):
        s, m = self.settings, len(self.initial_hz)
        self.fits += 1
        last = self.measured_hz.copy()
        if fr is None:
            self.measured_hz[:] = math.nan
            self.sigma_rel[:] = math.inf
            self.detection[:] = 0.0
        else:
            self.measured_hz[:], self.sigma_rel[:], self.detection[:] = fr, sig, dJ
        ok = True
        for i in range(m):
            was = self.confident[i]
            lim = 1.5 if was else 1.0
            good = self.sigma_rel[i] <= lim * s.sigma_confident and self.detection[i] >= (
                0.5 if was else 1.0
            ) * s.detection
            # a new confident mode needs `persist` successive agreeing frames
            agree = abs(self.measured_hz[i] / last[i] - 1.0) <= 2 * s.sigma_confident
            self._streak[i] = self._streak[i] + 1 if (good and agree) else (1 if good else 0)
            ok = ok and good and (was or self._streak[i] >= s.persist)
            self.confident[i] = ok
            if ok:
                self.target_hz[i] = self.measured_hz[i]
                self._slewing = True

    def diagnostics(self) -> dict:
        """Return published and measured frequencies (Hz), uncertainty, detection, confidence."""
        return {
            'frequencies_hz': self.frequencies_hz.tolist(),
            'measured_hz': self.measured_hz.tolist(),
            'sigma_rel': self.sigma_rel.tolist(),
            'detection': self.detection.tolist(),
            'confident': self.confident.tolist(),
            'frames': self.frames,
        }
