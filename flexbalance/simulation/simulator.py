"""
The offline closed loop: plant + any scheme at the sample rate, no ROS.

Per sample ``k`` (controller output held over the sample, ZOH)::

    y_ideal[k], y[k] = IMU(x[k], d[k])          ideal and measured (noisy, quantised) outputs
    u[k]             = scheme.step(y[k], r[k])
    x[k+1]           = plant(x[k], u[k], d[k])

Deterministic for a seed.  Give a sequence of parameter sets to run plant variants at once,
vectorised; the scheme keeps its nominal design and runs batched.  Give a sequence of schemes
(parameter candidates) to run one per variant side by side.

The loop runs compiled (:mod:`.compiled`) for every engine scheme, fixed or adapting, and as the
Python reference loop of :func:`_run` for any other object or when ``engine='reference'`` (or
the environment's ``FLEXBALANCE_SIMULATOR=reference``) selects it; both give the same
trajectory for a seed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import sys
import time as _time
from typing import Callable, Optional, Sequence

import numpy as np

from . import compiled
from .scenarios import Scenario
from ..model.parameters import ImuParameters, PlantParameters
from ..model.plant import FlexiblePendulum, ParamsLike


@dataclass
class SimulationResult:
    """
    Time series of one closed-loop run.

    Arrays have a leading time axis of N samples and, for a batch, a variant axis next.

    Attributes
    ----------
    t : (N,) s
    x : (N, [V,] 9) plant state at the sample instants
    y_ideal, y : (N, [V,] 3) ideal and measured ``(φ_m, φ̇_m, a_m)``
    u : (N, [V]) torque request, N·m (the actuator saturates it)
    reference : (N, 2) ``(φ_des, φ̇_des)``
    disturbance : (N, [V]) N·m
    scheme_names : list of (time, name) — which scheme ran from when
    wall_time : float, s

    """

    t: np.ndarray
    x: np.ndarray
    y_ideal: np.ndarray
    y: np.ndarray
    u: np.ndarray
    reference: np.ndarray
    disturbance: np.ndarray
    scheme_names: list = field(default_factory=list)
    wall_time: float = 0.0
    dt: float = 0.001

    @property
    def phi(self):
        """Rigid angle φ (rad)."""
        return self.x[..., 1]

    @property
    def tau(self):
        """Delivered actuator torque τ (N·m)."""
        return self.x[..., 0]

    def as_dict(self) -> dict:
        """Plain lists for JSON."""
        return {
            't': self.t.tolist(),
            'state': self.x.tolist(),
            'y_ideal': self.y_ideal.tolist(),
            'y_measured': self.y.tolist(),
            'u': self.u.tolist(),
            'reference': self.reference.tolist(),
            'disturbance': self.disturbance.tolist(),
            'schemes': [[t, n] for t, n in self.scheme_names],
        }


def with_ideal_sensor(params: PlantParameters) -> PlantParameters:
    """Return the same plant with noise and quantisation switched off."""
    imu = params.imu
    return params.replace(imu=ImuParameters(imu.noise_variance, imu.quantisation, ideal=True))


def _candidates(params, scheme):
    """Return ``(params, scheme)`` with one scheme per variant made one :class:`SchemeSet`."""
    if not isinstance(scheme, (list, tuple)):
        return params, scheme
    scheme = SchemeSet(scheme)
    if isinstance(params, PlantParameters):
        params = [params] * len(scheme.members)
    if len(params) != len(scheme.members):
        raise ValueError(
            f'scheme: {len(scheme.members)} schemes for {len(params)} plant variants'
        )
    return params, scheme


def simulate(
    params: ParamsLike,
    scheme,
    scenario: Scenario | None = None,
    *,
    n_samples: Optional[int] = None,
    reference=None,
    disturbance=None,
    seed=0,
    ideal_sensor=False,
    initial_tilt=0.0,
    switches: Sequence = (),
    progress: Optional[Callable[[float], None]] = None,
    engine: Optional[str] = None,
) -> SimulationResult:
    """
    Run the closed loop.

    Parameters
    ----------
    params : PlantParameters or sequence of PlantParameters
        The plant, or plant variants run at once (results get a variant axis).
    scheme : Scheme or sequence of Scheme
        Any object with ``reset(measurement, last_command, reference)`` and
        ``step(measurement, reference) -> torque``; or one scheme per plant variant (parameter
        candidates; one ``params`` is then used for every candidate).
    scenario : Scenario, optional
        Reference and disturbance signals; alternatively give ``n_samples`` and optionally
        ``reference`` and ``disturbance``.
    n_samples : int, optional
        Samples to run without a scenario.
    reference : array_like, shape (N, 2), optional
        ``(φ_des, φ̇_des)`` per sample without a scenario (default zero).
    disturbance : array_like, shape (N,) or (N, V), optional
        Disturbance torque d per sample without a scenario, N·m (default zero).
    seed : int
        IMU noise seed.
    ideal_sensor : bool
        Switch noise and quantisation off.
    initial_tilt : float
        Initial angle φ(0) in rad (at rest, structure undeflected dynamically).
    switches : sequence of (time_s, scheme)
        Scheme changes mid-run; each new scheme is reset bumplessly from the current
        measurement and the last command.
    progress : callable, optional
        Called with the completed fraction (0..1) about every 5 %.
    engine : {'compiled', 'reference'}, optional
        The sample loop: compiled where the schemes allow it (default), or the Python reference.

    """
    if scenario is not None:
        reference = scenario.reference if reference is None else reference
        disturbance = scenario.disturbance if disturbance is None else disturbance
        n_samples = scenario.n_samples if n_samples is None else n_samples
    if n_samples is None:
        raise ValueError('simulate: give a scenario or n_samples')
    params, scheme = _candidates(params, scheme)
    if ideal_sensor:
        params = (
            with_ideal_sensor(params)
            if isinstance(params, PlantParameters)
            else [with_ideal_sensor(p) for p in params]
        )
    plant = FlexiblePendulum(params, seed=seed)
    N = int(n_samples)
    if N < 1:
        raise ValueError(f'n_samples: need at least one sample, got {N}')
    ref, dist = _inputs(plant, N, reference, disturbance)
    plant.reset(tilt=initial_tilt)
    pending = _applied_switches(switches, plant.dt, N)
    if compiled.selected_engine(engine) == 'compiled' and all(
        compiled.compiles(s) for s in [scheme] + [new for _, new in pending]
    ):
        return _run_compiled(plant, scheme, ref, dist, pending, progress)
    return _run(plant, scheme, ref, dist, pending, progress)


class SchemeSet:
    """
    Several schemes, one per plant variant, stepped side by side (parameter candidates).

    Parameters
    ----------
    members : sequence of Scheme
        One single-plant scheme per variant.

    """

    def __init__(self, members):
        self.members = list(members)
        if not self.members:
            raise ValueError('scheme: need at least one scheme')
        self.name = getattr(self.members[0], 'name', type(self.members[0]).__name__)

    @property
    def last_command(self):
        return np.array([s.last_command for s in self.members])

    def reset(self, measurement, last_command=0.0, reference=(0.0, 0.0)):
        """Reset member ``i`` from row ``i`` of the measurement (V, 3) and of the command."""
        V = len(self.members)
        commands = np.broadcast_to(np.asarray(last_command, dtype=float), (V,))
        for s, y, u in zip(self.members, measurement, commands):
            s.reset(y, float(u), reference)
        return self

    def step(self, measurement, reference=(0.0, 0.0)):
        """Return the commands (V,) of member ``i`` for row ``i`` of the measurement."""
        return np.array([s.step(y, reference) for s, y in zip(self.members, measurement)])


def _applied_switches(switches, dt, N):
    """
    Return the switches in the order the sample loop applies them, as ``(sample, scheme)``.

    The loop looks only at the earliest pending switch: one before the start, a second one at
    the same sample or one after the end holds back every later one.
    """
    pending = sorted(((int(round(t / dt)), s) for t, s in switches), key=lambda p: p[0])
    applied, last = [], -1
    for k, new in pending:
        if not last < k < N:
            break
        applied.append((k, new))
        last = k
    return applied


def _run_compiled(plant, scheme, ref, dist, pending, progress) -> SimulationResult:
    """Run :func:`simulate`'s loop compiled: in segments between switches and progress marks."""
    N = len(ref)
    names = [(0.0, getattr(scheme, 'name', type(scheme).__name__))]
    start = _time.perf_counter()
    loop = compiled._Loop(plant, ref, dist)
    scheme.reset(loop.measurement(0), 0.0, ref[0])
    report_every = max(1, N // 20)
    marks = set(range(report_every, N + 1, report_every)) if progress is not None else set()
    switch_at = dict(pending)
    bounds = sorted(marks | set(switch_at) | {0, N})
    for k0, k1 in zip(bounds[:-1], bounds[1:]):
        if k0 in switch_at:
            new = switch_at[k0]
            new.reset(loop.measurement(k0), scheme.last_command, ref[k0])
            scheme = new
            names.append((k0 * plant.dt, getattr(new, 'name', type(new).__name__)))
        loop.run(k0, k1, scheme)
        if k1 in marks:
            progress(k1 / N)
    wall = _time.perf_counter() - start
    xs, yi, ym, us = loop.result_arrays()
    return SimulationResult(
        np.arange(N) * plant.dt, xs, yi, ym, us, ref, np.array(dist), names, wall, plant.dt
    )


def _inputs(plant, N, reference, disturbance):
    """Return the reference (N, 2) and the disturbance (N[, V]) checked and broadcast."""
    V = plant.n_variants if plant.batched else None
    vshape = () if V is None else (V,)
    ref = np.zeros((N, 2)) if reference is None else np.asarray(reference, dtype=float)
    dist = np.zeros((N,) + vshape) if disturbance is None else np.asarray(disturbance, dtype=float)
    if ref.shape != (N, 2):
        raise ValueError(f'reference: expected shape {(N, 2)}, got {ref.shape}')
    if dist.shape[0] != N:
        raise ValueError(f'disturbance: expected {N} samples, got {dist.shape[0]}')
    if V and dist.ndim == 1:
        dist = dist[:, None]  # one disturbance signal for every variant
    return ref, np.broadcast_to(dist, (N,) + vshape)


def _run(plant, scheme, ref, dist, pending, progress) -> SimulationResult:
    """Run the sample loop of :func:`simulate` from the reset ``plant`` (the reference path)."""
    N = len(ref)
    vshape = dist.shape[1:]
    yi = np.empty((N,) + vshape + (3,))
    ym = np.empty((N,) + vshape + (3,))
    us = np.empty((N,) + vshape)
    pending = list(pending)
    names = [(0.0, getattr(scheme, 'name', type(scheme).__name__))]

    start = _time.perf_counter()
    y_ideal, y = plant.measure(dist[0])
    scheme.reset(y, 0.0, ref[0])
    report_every = max(1, N // 20)
    # plain floats for one plant: numpy scalars make the per-sample arithmetic several times slower
    dist_k = dist.tolist() if not vshape else dist
    out_rec = np.empty((N,) + plant._out.shape)
    for k in range(N):
        d = dist_k[k]
        if k:
            y_ideal, y = plant.measure(d)
        if pending and pending[0][0] == k:
            _, new = pending.pop(0)
            new.reset(y, scheme.last_command, ref[k])
            scheme = new
            names.append((k * plant.dt, getattr(new, 'name', type(new).__name__)))
        u = scheme.step(y, ref[k])
        out_rec[k] = plant._out  # [x, C x]: the state, recorded in one copy
        yi[k] = y_ideal
        ym[k] = y
        us[k] = u
        plant.step(u, d)
        if progress is not None and (k + 1) % report_every == 0:
            progress((k + 1) / N)
    wall = _time.perf_counter() - start
    xs = out_rec[..., :9]
    return SimulationResult(
        np.arange(N) * plant.dt, xs, yi, ym, us, ref, np.array(dist), names, wall, plant.dt
    )


def text_progress(label: str, stream=None):
    """Return a simple progress callback printing ``label  45 %`` on one line."""
    stream = stream or sys.stderr

    def show(fraction):
        stream.write(f'\r{label} {100 * fraction:5.1f} %')
        if fraction >= 1.0:
            stream.write('\n')
        stream.flush()

    return show
