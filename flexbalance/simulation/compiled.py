"""
The simulator's dispatch to the compiled sample loop (:mod:`.kernel`), and the switch back.

:func:`~flexbalance.simulation.simulator.simulate` runs the compiled loop whenever every scheme of
the run is a plain :class:`~flexbalance.schemes.base.Scheme` (a designed linear core, its clamps
and the gravity term — every fixed scheme).  A scheme that adapts while running (the engine's
hooks), or any other object with ``reset``/``step``, runs on the reference path: the Python
loop over samples, kept as the definition the tests compare the compiled loop against.

``FLEXBALANCE_SIMULATOR=reference`` in the environment (or ``engine='reference'``) selects the
reference path for every run.
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
import os

import numpy as np

from ..errors import NonFiniteInputError
from ..schemes.base import Scheme

ENGINE_VARIABLE = 'FLEXBALANCE_SIMULATOR'
ENGINES = ('compiled', 'reference')


@functools.lru_cache(maxsize=None)
def _kernel():
    """Import the compiled loop on first use (numba and LLVM load only for a simulation)."""
    return importlib.import_module(f'{__package__}.kernel')


def selected_engine(engine=None) -> str:
    """Return the engine a run uses: ``engine``, else the environment's, else ``'compiled'``."""
    chosen = engine or os.environ.get(ENGINE_VARIABLE) or 'compiled'
    if chosen not in ENGINES:
        raise ValueError(f'simulator engine: expected one of {ENGINES}, got {chosen!r}')
    return chosen


def compiles(scheme) -> bool:
    """Return whether the compiled loop runs ``scheme`` (plain engine schemes only)."""
    members = getattr(scheme, 'members', [scheme])
    return _numba_installed() and all(_plain(s) for s in members)


@functools.lru_cache(maxsize=None)
def _numba_installed() -> bool:
    return importlib.util.find_spec('numba') is not None


def _plain(scheme) -> bool:
    cls = type(scheme)
    return (
        isinstance(scheme, Scheme)
        and not scheme._hooked
        and cls.step is Scheme.step
        and cls._step_batch is Scheme._step_batch
    )


class _Loop:
    """The arrays of one compiled run: the plant's, the noise, the records."""

    def __init__(self, plant, ref, dist):
        N, V = len(ref), plant.n_variants
        kernel = _kernel()
        self.plant = plant
        self.out, prop, gains = plant.loop_arrays()
        self.ideal = plant.imu.ideal
        noise = np.zeros((0, V, 3)) if self.ideal else plant.imu.noise_samples(N)
        imu = plant.imu.loop_arrays()
        self.quant_mode = (  # the IMU model's choice: see ImuErrorModel.measure
            kernel.QUANTISE_BY_INVERSE
            if plant.batched and np.all(imu[2])
            else kernel.QUANTISE_BY_DIVISION
        )
        self.plant_arrays = (self.out, np.zeros((V, prop.shape[1])), prop, gains, imu)
        dist_v = np.ascontiguousarray(np.broadcast_to(dist.reshape(N, -1), (N, V)))
        self.signals = (np.ascontiguousarray(ref), dist_v, noise.reshape(len(noise), V, 3))
        self.records = (np.empty((N, V, 9)), np.empty((N, V, 3)), np.empty((N, V, 3)),
                        np.empty((N, V)))

    def measurement(self, k):
        """Return the measurement at sample ``k`` (also recorded), shaped as the plant's."""
        _, yi, y, _ = self.records
        _, dist, noise = self.signals
        _kernel().measure(
            k, self.out, dist, self.plant_arrays[3], self.plant_arrays[4], noise, self.ideal,
            self.quant_mode, yi, y,
        )
        return y[k].copy() if self.plant.batched else y[k, 0].copy()

    def run(self, k0, k1, scheme):
        """Run samples ``k0 … k1 − 1`` with ``scheme``; raise if a command is not finite."""
        members = getattr(scheme, 'members', None)
        packed = _pack(members or [scheme], members is None, self.out.shape[0])
        kernel = _kernel()
        products = (
            kernel.PRODUCT_PADDED if members is not None
            else kernel.PRODUCT_BATCH if self.plant.batched
            else kernel.PRODUCT_PER_ROW
        )
        stop = kernel.run_samples(
            k0, k1, self.plant_arrays, packed + (products,), self.signals, self.records,
            self.ideal, self.quant_mode,
        )
        last_u = self.records[3][stop - 1] if stop > k0 else None
        _unpack(members or [scheme], members is None, packed, last_u)
        if stop < k1:
            _refuse(members or [scheme], self.plant.batched, self.records[2][stop],
                    self.signals[0][stop])

    def result_arrays(self):
        """Return ``(x, y_ideal, y, u)`` without the variant axis for one plant."""
        if self.plant.batched:
            return self.records
        return tuple(r[:, 0] for r in self.records)


def _pack(schemes, shared, V):
    """Return the scheme tuple of :func:`kernel.run_samples`, padded to the largest order."""
    n = max(s._n for s in schemes)
    M = np.zeros((len(schemes), n + 6, n + 2))
    gains = np.empty((len(schemes), 4))
    z = np.zeros((V, n + 6))
    for i, s in enumerate(schemes):
        m = s._n
        M[i, :m, :m] = s._M[:m, :m]
        M[i, :m, n:] = s._M[:m, m:]
        M[i, n:, :m] = s._M[m:, :m]
        M[i, n:, n:] = s._M[m:, m:]
        gains[i] = (float(s._gravity), s._mgl, s._tmax, s._decay)
        rows = slice(None) if shared else slice(i, i + 1)
        state = s._z.reshape(-1, m + 6)
        z[rows, :m] = state[:, :m]
        z[rows, n:] = state[:, m:]
    scheme_of = np.zeros(V, dtype=np.int64) if shared else np.arange(V, dtype=np.int64)
    offset = np.array(
        np.broadcast_to(schemes[0]._offset, (V,)) if shared else [s._offset for s in schemes],
        dtype=float,
    )
    return z, M, scheme_of, gains, offset, n


def _unpack(schemes, shared, packed, last_u):
    """Write the advanced work vectors, offsets and last commands back into the schemes."""
    z, _, _, _, offset, n = packed
    for i, s in enumerate(schemes):
        m = s._n
        rows = z if shared else z[i: i + 1]
        state = np.concatenate([rows[:, :m], rows[:, n:]], axis=1)
        batched = s._z.ndim == 2
        s._z = np.ascontiguousarray(state if batched else state[0])
        if shared:
            s._offset = np.array(offset) if batched else float(offset[0])
        else:
            s._offset = float(offset[i])
        if last_u is not None:
            u = last_u if shared else last_u[i: i + 1]
            s.last_command = np.array(u) if batched else float(u[0])


def _refuse(schemes, batched, y, reference):
    """Raise the engine's error for a non-finite command; clean the inputs as the engine does."""
    for s in schemes:
        z = s._z
        np.nan_to_num(z[..., s._n: s._n + 5], copy=False, nan=0.0, posinf=0.0, neginf=0.0)
    if batched:
        raise NonFiniteInputError(f'{schemes[0].name}: non-finite input in the batch; state kept')
    bad = np.concatenate([y[0], reference]).tolist()
    raise NonFiniteInputError(f'{schemes[0].name}: non-finite input {bad}; state kept')
