"""
The simulator's dispatch to the compiled sample loop (:mod:`.kernel`), and the switch back.

:func:`~flexbalance.simulation.simulator.simulate` runs the compiled loop whenever every scheme of
the run is a plain :class:`~flexbalance.schemes.base.Scheme` (a designed linear core, its clamps
and the gravity term — every fixed scheme) or one that adapts through the engine's hooks in a
form the loop knows (``compiles_hooks``: the adaptive notches; :func:`kernel.run_hooked` runs
their per-sample hook and stops where their Python analysis or retuning is due).  Any other
object with ``reset``/``step`` runs on the reference path: the Python loop over samples, kept
as the definition the tests compare the compiled loop against.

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
    """Return whether the compiled loop runs ``scheme`` (plain or hooked engine schemes)."""
    members = getattr(scheme, 'members', None)
    if members is not None:
        return _numba_installed() and all(_plain(s) for s in members)
    return _numba_installed() and (_plain(scheme) or _hooked(scheme))


def _hooked(scheme) -> bool:
    """Return whether ``scheme`` adapts through the engine's hooks in a form the loop runs."""
    return isinstance(scheme, Scheme) and scheme._hooked and getattr(
        scheme, 'compiles_hooks', False
    )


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
            self.quant_mode, yi, y, np.empty(len(self.out)),
        )
        return y[k].copy() if self.plant.batched else y[k, 0].copy()

    def run(self, k0, k1, scheme):
        """Run samples ``k0 … k1 − 1`` with ``scheme``; raise if a command is not finite."""
        if _hooked(scheme):
            return self._run_hooked(k0, k1, scheme)
        members = getattr(scheme, 'members', None)
        packed = _pack(members or [scheme], members is None, self.out.shape[0])
        stop = _kernel().run_samples(
            k0, k1, self.plant_arrays, packed, self.signals, self.records, self.ideal,
            self.quant_mode,
        )
        last_u = self.records[3][stop - 1] if stop > k0 else None
        _unpack(members or [scheme], members is None, packed, last_u)
        if stop < k1:
            _refuse(members or [scheme], self.plant.batched, self.records[2][stop],
                    self.signals[0][stop])

    def _run_hooked(self, k0, k1, scheme):
        """
        Run a hooked scheme: the loop up to each sample whose Python part is due, then that.

        A batch runs the scheme's per-variant copies, each with its own tracker.
        """
        kernel = _kernel()
        members = scheme.clones if self.plant.batched else [scheme]
        packed = _Hooked(members)
        tail = np.zeros(len(members), dtype=np.int64)
        k, why = k0, kernel.STOP_TAIL
        while why == kernel.STOP_TAIL:
            k, why = kernel.run_hooked(
                k, k1, self.plant_arrays, packed.scheme, packed.hooks, self.signals,
                self.records, self.ideal, self.quant_mode, tail,
            )
            if why == kernel.STOP_TAIL:
                for v in np.flatnonzero(tail).tolist():
                    packed.unload(v, frame_due=tail[v] == kernel.TAIL_FRAME)
                    members[v].compiled_tail()
                    packed.load(v, rings=False)
        for v in range(len(members)):
            packed.unload(v, rings=True)
        if self.plant.batched:
            scheme.last_command = np.array([m.last_command for m in members])
        if why == kernel.STOP_NOT_FINITE:
            y = self.records[2][k]
            scheme.step(y if self.plant.batched else y[0], self.signals[0][k])  # raises
            raise NonFiniteInputError(f'{scheme.name}: non-finite command; state kept')

    def result_arrays(self):
        """Return ``(x, y_ideal, y, u)`` without the variant axis for one plant."""
        if self.plant.batched:
            return self.records
        return tuple(r[:, 0] for r in self.records)


def _pack(schemes, shared, V):
    """Return the scheme tuple of :func:`kernel.run_samples`, padded to the largest order."""
    forms = [s.compiled_form() for s in schemes]
    n = max(f.n for f in forms)
    M = np.zeros((len(schemes), n + 6, n + 2))
    gains = np.empty((len(schemes), 4))
    z = np.zeros((V, n + 6))
    for i, f in enumerate(forms):
        m = f.n
        M[i, :m, :m] = f.M[:m, :m]
        M[i, :m, n:] = f.M[:m, m:]
        M[i, n:, :m] = f.M[m:, :m]
        M[i, n:, n:] = f.M[m:, m:]
        gains[i] = f.gains
        rows = slice(None) if shared else slice(i, i + 1)
        state = f.z.reshape(-1, m + 6)
        z[rows, :m] = state[:, :m]
        z[rows, n:] = state[:, m:]
    scheme_of = np.zeros(V, dtype=np.int64) if shared else np.arange(V, dtype=np.int64)
    offset = np.array(
        np.broadcast_to(forms[0].offset, (V,)) if shared else [f.offset for f in forms],
        dtype=float,
    )
    return z, M, scheme_of, gains, offset, n


def _unpack(schemes, shared, packed, last_u):
    """Write the advanced work vectors, offsets and last commands back into the schemes."""
    z, _, _, _, offset, n = packed
    for i, s in enumerate(schemes):
        form = s.compiled_form()
        m = form.n
        rows = z if shared else z[i: i + 1]
        state = np.concatenate([rows[:, :m], rows[:, n:]], axis=1)
        batched = form.z.ndim == 2
        if shared:
            new_offset = np.array(offset) if batched else float(offset[0])
        else:
            new_offset = float(offset[i])
        if last_u is None:
            command = s.last_command
        else:
            u = last_u if shared else last_u[i: i + 1]
            command = np.array(u) if batched else float(u[0])
        s.set_compiled_state(state if batched else state[0], new_offset, command)


def _refuse(schemes, batched, y, reference):
    """Raise the engine's error for a non-finite command; clean the inputs as the engine does."""
    for s in schemes:
        form = s.compiled_form()
        np.nan_to_num(form.z[..., form.n: form.n + 5], copy=False, nan=0.0, posinf=0.0,
                      neginf=0.0)
    if batched:
        raise NonFiniteInputError(f'{schemes[0].name}: non-finite input in the batch; state kept')
    bad = np.concatenate([y[0], reference]).tolist()
    raise NonFiniteInputError(f'{schemes[0].name}: non-finite input {bad}; state kept')


class _Hooked:
    """The arrays of :func:`kernel.run_hooked` for hooked schemes, one object per variant."""

    def __init__(self, members):
        kernel = _kernel()
        self.members = members
        forms = [m.compiled_form() for m in members]
        n = max(f.n for f in forms)
        V = len(members)
        self.z = np.zeros((V, n + 6))
        self.M = np.zeros((V, (n + 6) * (n + 3)))
        self.dims = np.array([f.n for f in forms], dtype=np.int64)
        self.sg = np.zeros((V, 5))
        self.trackers = trackers = [m.compiled_hooks()[2] for m in members]
        forms = [t.loop_form() for t in trackers]
        table_len = max(len(f[0]) for f in forms)
        fft = max(f[2] for f in forms)
        modes = max(len(t.frequencies_hz) for t in trackers)
        self.hf = np.zeros((V, kernel.N_HF))
        self.hi = np.zeros((V, kernel.N_HI), dtype=np.int64)
        self.tables = np.zeros((V, table_len))
        self.rings = np.zeros((V, 2, 2 * fft))
        self.freqs = np.zeros((V, 2, modes))
        self.matrices = [None] * V  # the work matrix each row holds
        for v, (table, decimation, fft_size, hop, settle, max_step) in enumerate(forms):
            self.tables[v, :len(table)] = table
            self.hi[v, kernel.HI_DECIMATION:] = (decimation, fft_size, hop, settle, len(table))
            self.hf[v, kernel.HF_MAX_STEP] = max_step
            self.load(v)
        self.scheme = (self.z, self.M, self.dims, self.sg)
        self.hooks = (self.hf, self.hi, self.tables, self.rings, self.freqs)

    def load(self, v, rings=True):
        """
        Copy member ``v``'s state into row ``v`` (its work matrix may have been retuned).

        ``rings``: the tracker's rings too (its analysis and retuning never write them).
        """
        kernel = _kernel()
        form = self.members[v].compiled_form()
        n = form.n
        if n != self.dims[v]:
            raise ValueError(f'{self.members[v].name}: the order changed while running')
        self.z[v, :n + 6] = form.z
        if form.M is not self.matrices[v]:  # a retune swaps the matrix whole
            self.M[v, :form.M.size] = form.M.ravel()
            self.matrices[v] = form.M
        self.sg[v] = form.gains + (form.offset,)
        floats, ints, tracker = self.members[v].compiled_hooks()
        t_floats, t_ints, ring_a, ring_u, freq, target = tracker.loop_state()
        hf, hi = self.hf[v], self.hi[v]
        hf[kernel.HF_AUX: kernel.HF_SIGN + 1] = floats
        hf[kernel.HF_ACC_A], hf[kernel.HF_ACC_U], _ = t_floats
        hi[kernel.HI_SAMPLES: kernel.HI_JOB + 1] = ints
        hi[kernel.HI_K: kernel.HI_PENDING + 1] = t_ints
        if rings:
            self.rings[v, 0, :len(ring_a)] = ring_a
            self.rings[v, 1, :len(ring_u)] = ring_u
        self.freqs[v, 0, :len(freq)] = freq
        self.freqs[v, 1, :len(target)] = target

    def unload(self, v, frame_due=False, rings=False):
        """
        Write row ``v`` back into member ``v`` (and queue its frame's analysis if due).

        ``rings``: the tracker's rings too (a queued analysis reads them, and the run's end).
        """
        kernel = _kernel()
        member = self.members[v]
        n = int(self.dims[v])
        z = self.z[v, :n + 6].copy()
        member.set_compiled_state(z, float(self.sg[v, 4]), float(z[n + 5]))
        floats, ints = self.hf[v].tolist(), self.hi[v].tolist()
        member.set_compiled_hooks(floats[kernel.HF_AUX:], ints[kernel.HI_SAMPLES:])
        tracker = self.trackers[v]
        fft = int(self.hi[v, kernel.HI_FFT])
        modes = len(tracker.frequencies_hz)
        tracker.set_loop_state(
            [floats[kernel.HF_ACC_A], floats[kernel.HF_ACC_U], floats[kernel.HF_EXCITATION]],
            ints[kernel.HI_K:], *(
                (self.rings[v, 0, :2 * fft], self.rings[v, 1, :2 * fft])
                if rings or frame_due else (None, None)
            ),
            self.freqs[v, 0, :modes], frame_due,
        )
