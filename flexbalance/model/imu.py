"""
IMU measurement errors (SPEC §1.5): additive white Gaussian noise, then quantisation.

Signals are ``(φ_m [rad], φ̇_m [rad/s], a_m [m/s²])`` along the last axis.
"""

from __future__ import annotations

import numpy as np

from .parameters import ImuParameters


class ImuErrorModel:
    """
    Adds seedable white noise and quantises, per signal.

    Noise is drawn in blocks for speed; the stream is the same as drawing one sample at a time,
    so a run is reproducible for a seed whatever its length.

    Parameters
    ----------
    params : ImuParameters
        Noise variances and quantisation intervals; ``params.ideal`` disables both.
    seed : int or None
        Seed of the noise generator (``numpy.random.default_rng``).
    n_variants : int or None
        Number of plant variants measured at once (leading axis); ``None`` for a single one.

    """

    _BLOCK = 4096

    def __init__(self, params: ImuParameters, seed=None, n_variants=None):
        self.params = params
        self.ideal = params.ideal
        self._sigma = np.sqrt(np.asarray(params.noise_variance, dtype=float))
        q = np.asarray(params.quantisation, dtype=float)
        self._quant = np.where(q > 0.0, q, 1.0)
        self._quant_on = q > 0.0
        self._all_quantised = bool(np.all(self._quant_on))
        self._quant_list = self._quant.tolist()
        self._inv_quant = 1.0 / self._quant
        self._rng = np.random.default_rng(seed)
        self._shape = (3,) if n_variants is None else (n_variants, 3)
        self._block = np.empty((0,) + self._shape)
        self._pos = 0

    def noise(self) -> np.ndarray:
        """Return the next noise sample, shape ``(3,)`` or ``(n_variants, 3)``."""
        if self._pos >= len(self._block):
            self._block = self._rng.standard_normal((self._BLOCK,) + self._shape) * self._sigma
            self._pos = 0
        n = self._block[self._pos]
        self._pos += 1
        return n

    def noise_samples(self, n: int) -> np.ndarray:
        """
        Return the next ``n`` noise samples: the same as ``n`` calls of :meth:`noise`.

        The rest of the block :meth:`noise` drew first, then exactly the samples still needed:
        the generator's stream goes on where a block ends, so no block is drawn beyond them.
        """
        out = np.empty((n,) + self._shape)
        held = min(n, len(self._block) - self._pos)
        out[:held] = self._block[self._pos: self._pos + held]
        self._pos += held
        if held < n:
            rest = out[held:]
            self._rng.standard_normal(out=rest)
            rest *= self._sigma
        return out

    def loop_arrays(self) -> np.ndarray:
        """Return ``[Δ, 1/Δ, quantised]`` per signal as rows of a (3, 3) array (compiled loop)."""
        return np.array([self._quant, self._inv_quant, self._quant_on], dtype=float)

    def quantise(self, y: np.ndarray) -> np.ndarray:
        """Round each signal to the nearest multiple of its interval (Δ = 0: unchanged)."""
        return np.where(self._quant_on, np.round(y / self._quant) * self._quant, y)

    def measure(self, y_ideal: np.ndarray) -> np.ndarray:
        """Measured outputs from ideal ones: noise first, then quantisation (SPEC §1.5 order)."""
        if self.ideal:
            return np.array(y_ideal, dtype=float, copy=True)
        noisy = y_ideal + self.noise()
        if noisy.ndim == 1 and self._all_quantised:
            # three scalars: plain Python rounding is several times faster than numpy here;
            # a value with no finite multiple (inf, NaN, beyond float range / Δ) passes as it is,
            # as np.round leaves it, rather than raising
            out = []
            for v, qi in zip(noisy.tolist(), self._quant_list):
                x = v / qi
                out.append(round(x) * qi if x - x == 0.0 else v)
            return np.array(out)
        if self._all_quantised:
            return np.round(noisy * self._inv_quant) * self._quant
        return self.quantise(noisy)
