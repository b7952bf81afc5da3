"""
The common interface and engine of every balance-control scheme.

Every scheme of SPEC §2 is, per sample, a discrete linear core plus (optionally) PD+'s
nonlinear gravity compensation.  With the input vector

    v[k] = [φ_m, φ̇_m, a_m, φ_des, φ̇_des]      (rad, rad/s, m/s², rad, rad/s)

the difference equations are

    g[k]     = C_g x[k] + D_g v[k]                       angle used for gravity compensation
    u[k]     = C x[k] + D v[k] − m g l sin(g[k])         (gravity term only if enabled)
    u_out[k] = clip(u[k] + b[k], −T_max, T_max)          b: bumpless-transfer offset
    x[k+1]   = A x[k] + B v[k] + E u_out[k]              E: observers see the command sent
    b[k+1]   = b[k] · exp(−T_s / T_bumpless)

A scheme class only *designs* ``(A, B, C, D, C_g, D_g, E)`` from its parameters, when the
parameters are set; :meth:`Scheme.step` never designs.  The same code runs one plant
(``x`` of shape (n,)) or a batch of plant variants (shape (V, n)), so a scheme object runs in
the offline simulator, the robustness study and the ROS controller node unchanged.

Bumpless switching: :meth:`Scheme.reset` puts ``x`` at the steady state the core would reach
for the current measurement held constant, and sets ``b`` so the first command equals the last
command sent by the previous scheme; ``b`` then decays with time constant ``T_bumpless``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, fields
import math
from typing import Any, ClassVar, Dict, Mapping, NamedTuple

import numpy as np

from ..errors import NonFiniteInputError, SchemeParameterError
from ..model.linear import row_order_matrix
from ..model.parameters import PlantParameters
from ..units import check_fields, param

N_INPUTS = 5
SCHEME_INPUT_NAMES = ['phi_m', 'dphi_m', 'a_m', 'phi_des', 'dphi_des']


@dataclass(frozen=True)
class SchemeParameters:
    """
    Base of every scheme's parameter set.  Subclasses add fields made with :func:`param`.

    Validation on construction: numbers finite and within their declared range, tuples of the
    declared length; subclasses add checks in ``check()``.
    """

    bumpless_time_constant: float = param(
        0.05,
        's',
        'decay time of the bumpless-transfer offset after a scheme switch',
        minimum=0.0,
        exclusive_minimum=True,
    )

    def __post_init__(self):
        check_fields(self, SchemeParameterError)
        self.check()

    def check(self):
        """Cross-field validation; raise :class:`SchemeParameterError` naming the field."""

    def replace(self, **changes) -> 'SchemeParameters':
        unknown = sorted(set(changes) - {f.name for f in fields(self)})
        if unknown:
            raise SchemeParameterError(
                f'unknown parameter(s) {unknown} for {type(self).__name__}; valid: {self.names()}'
            )
        return dataclasses.replace(self, **changes)

    @classmethod
    def names(cls):
        return [f.name for f in fields(cls)]

    @classmethod
    def describe(cls):
        """``[(name, default, unit, description, min, max)]`` for docs, CLI and ROS descriptors."""
        out = []
        for f in fields(cls):
            md = f.metadata
            out.append(
                (
                    f.name,
                    f.default,
                    md.get('unit', ''),
                    md.get('description', ''),
                    md.get('min'),
                    md.get('max'),
                )
            )
        return out

    def to_dict(self) -> Dict[str, Any]:
        return {
            f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
            for f in fields(self)
        }


@dataclass(frozen=True)
class ControllerCore:
    """
    The designed matrices of a scheme (see the module docstring for the equations).

    Shapes, with ``n`` controller states: A (n, n), B (n, 5), C (n,), D (5,), C_g (n,),
    D_g (5,), E (n,).  ``gravity_compensation`` enables the ``− m g l sin(g)`` term.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    C_g: np.ndarray
    D_g: np.ndarray
    E: np.ndarray
    gravity_compensation: bool = True

    def __post_init__(self):
        n = np.asarray(self.A).shape[0] if np.ndim(self.A) == 2 else 0
        shapes = {
            'A': (n, n),
            'B': (n, N_INPUTS),
            'C': (n,),
            'D': (N_INPUTS,),
            'C_g': (n,),
            'D_g': (N_INPUTS,),
            'E': (n,),
        }
        for name, shape in shapes.items():
            arr = np.asarray(getattr(self, name), dtype=float).reshape(shape)
            if not np.all(np.isfinite(arr)):
                raise SchemeParameterError(f'design produced non-finite {name}')
            object.__setattr__(self, name, arr)

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    def linearised(self, mgl: float):
        """
        Return the linear discrete controller ``(A_l, B_l, C_l, D_l)``.

        ``x⁺ = A_l x + B_l v, u = C_l x + D_l v`` with ``sin g ≈ g`` and the ``E u`` feedback
        closed (no saturation, no offset).
        """
        C_l = self.C - (mgl * self.C_g if self.gravity_compensation else 0.0)
        D_l = self.D - (mgl * self.D_g if self.gravity_compensation else 0.0)
        A_l = self.A + np.outer(self.E, C_l)
        B_l = self.B + np.outer(self.E, D_l)
        return A_l, B_l, C_l, D_l


class CompiledForm(NamedTuple):
    """
    A scheme's engine as a compiled sample loop runs it (see :meth:`Scheme.compiled_form`).

    Attributes
    ----------
    M : ndarray, shape (n + 6, n + 2), or (n + 6, n + 3) with the hooks
        The work matrix: ``z · M = [p⁺, u_lin, g (, auxiliary output)]``.
    z : ndarray, shape (n + 6,) or (V, n + 6)
        The work vector(s) ``[p, v, u_prev]``.
    n : int
        The controller's order.
    gains : tuple of float
        ``(gravity compensation on (0/1), m g l (N·m), T_max (N·m), offset decay per sample)``.
    offset : float or ndarray, shape (V,)
        The bumpless-transfer offset, N·m.

    """

    M: np.ndarray
    z: np.ndarray
    n: int
    gains: tuple
    offset: Any


class Scheme:
    """
    Base class of every balance-control scheme.

    Subclasses set ``name``, ``Parameters`` (a :class:`SchemeParameters` subclass),
    optionally ``presets`` and ``default_preset``, and implement :meth:`design`.

    Parameters
    ----------
    plant : PlantParameters
        The nominal plant the scheme is designed for (sample period, m g l, T_max, model).
    params : SchemeParameters, optional
        Gains; defaults to the ``default_preset`` (or the dataclass defaults).

    Notes
    -----
    Change parameters only with :meth:`set_parameters`, between two calls of :meth:`step`:
    the new design is computed first and swapped in whole only if it succeeds.

    """

    name: ClassVar[str] = ''
    description: ClassVar[str] = ''
    Parameters: ClassVar[type] = SchemeParameters
    presets: ClassVar[Mapping[str, Mapping[str, Any]]] = {}
    default_preset: ClassVar[str | None] = None
    # The hand-tuned preset the tuner starts from and compares with (when the default is the
    # tuner's own ``robust`` preset, its start must not be its previous result).
    hand_preset: ClassVar[str | None] = None
    # Engine hooks for a scheme that adapts while running (off for the fixed schemes).  With
    # ``_hooked`` the work matrix has a third output column whose value times ``_aux_gain`` is
    # added to u (a gain changed at run time without a redesign), ``_excitation`` (N·m) is
    # added to u (e.g. an identification probe), and ``_after_step(y, u)`` runs after every
    # finite single-plant sample with the measurement and the command sent.
    _hooked: ClassVar[bool] = False
    _aux_gain = 0.0
    _excitation = 0.0

    def __init__(self, plant: PlantParameters, params: SchemeParameters | None = None):
        self.plant = plant
        self.dt = plant.sample_period
        self._mgl = plant.gravity_torque_gain
        self._tmax = plant.torque_max
        if params is None:
            params = self.preset_parameters(self.default_preset)
        self._install(params)
        self._z = np.zeros(self.core.n_states + N_INPUTS + 1)
        self._offset = 0.0
        self.last_command = 0.0

    def __setstate__(self, state):
        """Restore a copy (``copy.deepcopy``, pickle), its work matrix in the row-order layout."""
        self.__dict__.update(state)
        if '_M' in state:
            self._M = row_order_matrix(self._M)  # a copy of the view is contiguous: BLAS's order

    # ---- parameters and design ----------------------------------------------------------
    @classmethod
    def hand_default(cls) -> str | None:
        """Return the hand-tuned preset: :attr:`hand_preset`, else the default preset."""
        return cls.hand_preset if cls.hand_preset is not None else cls.default_preset

    @classmethod
    def preset_parameters(cls, preset: str | None) -> SchemeParameters:
        if preset is None:
            return cls.Parameters()
        if preset not in cls.presets:
            raise SchemeParameterError(
                f'preset: {cls.name} has no preset {preset!r}; valid: {sorted(cls.presets)}'
            )
        return cls.Parameters(**cls.presets[preset])

    def design(self, params) -> ControllerCore:
        """
        Compute the controller matrices for ``params``.

        Raise SchemeParameterError if the design fails. Called when parameters are set, never from
        :meth:`step`.
        """
        raise NotImplementedError

    def _install(self, params):
        """Design for ``params`` and swap the design in; on failure nothing changes."""
        if not isinstance(params, self.Parameters):
            raise SchemeParameterError(
                f'{self.name}: expected {self.Parameters.__name__}, got {type(params).__name__}'
            )
        core = self.design(params)
        if not isinstance(core, ControllerCore):
            raise TypeError('design() must return a ControllerCore')
        n = core.n_states
        # Work vector z = [p, v, u_prev] with the pre-state p = x − E u_prev: the last command
        # is a sixth input, so one product z·M per sample yields [p⁺, u_lin, g]
        # (p⁺ = A x + B v, u_lin = C x + D v, g = C_g x + D_g v, x = p + E u_prev).
        rows_p = np.hstack([core.A.T, core.C[:, None], core.C_g[:, None]])
        rows_v = np.hstack([core.B.T, core.D[:, None], core.D_g[:, None]])
        row_u = np.concatenate([core.A @ core.E, [core.C @ core.E, core.C_g @ core.E]])[None, :]
        self.params = params
        self.core = core
        # numpy's own loop forms z·M's sums in row order, as the compiled sample loop does
        self._M = row_order_matrix(np.vstack([rows_p, rows_v, row_u]))
        self._E = core.E
        self._n = n
        self._gravity = core.gravity_compensation
        self._decay = math.exp(-self.dt / params.bumpless_time_constant)

    def set_parameters(self, **changes):
        """
        Change parameters by name; the running design is kept if validation or design fails.

        The controller state is re-initialised bumplessly from the last input.
        """
        last_v = np.array(self._last_v)  # read before the state size can change
        self._install(self.params.replace(**changes))
        self._reinitialise(last_v, self.last_command)

    # ---- running ---------------------------------------------------------------------------
    def reset(self, measurement, last_command=0.0, reference=(0.0, 0.0)):
        """
        Initialise from the current measurement and the last command sent.

        The measurement is ``(φ_m, φ̇_m, a_m)``, the command in N·m, so that taking over from
        another scheme causes no torque jump.

        ``measurement`` has shape (3,) or (V, 3) for V plant variants.
        """
        v = _inputs(measurement, reference)
        self._reinitialise(v, last_command)
        return self

    def _reinitialise(self, v, last_command):
        A_l, B_l, C_l, D_l = self.core.linearised(self._mgl)
        n = self._n
        x = np.zeros(v.shape[:-1] + (n,))
        if n:
            # steady state of the linearised core for v held: (I − A_l) x = B_l v
            lhs = np.eye(n) - A_l
            rhs = (v @ B_l.T).T
            try:
                x = np.linalg.solve(lhs, rhs).T
            except np.linalg.LinAlgError:
                x = np.linalg.lstsq(lhs, rhs, rcond=None)[0].T
        u_prev = np.broadcast_to(np.asarray(last_command, dtype=float), v.shape[:-1])
        self._z = np.ascontiguousarray(
            np.concatenate([x - self._E * u_prev[..., None], v, u_prev[..., None]], axis=-1)
        )
        self._offset = 0.0
        u0 = self._output()
        offset = u_prev - u0
        self._offset = float(offset) if not np.ndim(offset) else np.array(offset)
        self.last_command = float(u_prev) if not np.ndim(u_prev) else np.array(u_prev)

    def _output(self):
        """Command (with offset, before clipping) for the work vector as it stands."""
        return self._law(_columns(self._z @ self._M), np.sin, 0.0)

    def _law(self, w, sin, excitation):
        """
        Return the control law's command before the clamp (N·m) from the product ``w = z·M``.

        ``u = w_u − m g l sin(w_g) + b + k_aux w_aux + e`` (the gravity term if enabled, the
        last two only for a hooked scheme).  ``w`` is one sample's row, or a batch's columns
        first (:func:`_columns`); ``sin`` is :func:`math.sin` for one sample (the sine the
        compiled kernel calls) or :func:`numpy.sin`.  The bumpless reset passes no excitation
        ``e``: its offset must not cancel a probe.
        """
        n = self._n
        u = w[n]
        if self._gravity:
            u = u - self._mgl * sin(w[n + 1])
        u = u + self._offset
        if self._hooked:
            u = u + (self._aux_gain * w[n + 2] + excitation)
        return u

    def step(self, measurement, reference=(0.0, 0.0)):
        """
        Return the torque request ``u`` (N·m) of one sample.

        For measurement ``(φ_m, φ̇_m, a_m)`` and reference ``(φ_des, φ̇_des)``; a float, or
        shape (V,) for a batch.

        Raises
        ------
        NonFiniteInputError
            If the inputs are not finite; the scheme's state is left unchanged.

        """
        y = np.asarray(measurement, dtype=float)
        if y.ndim != 1:
            return self._step_batch(y, reference)
        z = self._z
        if y.shape != (3,) or z.ndim != 1:
            raise ValueError(f'measurement: expected shape {z.shape[:-1] + (3,)}, got {y.shape}')
        n = self._n
        z[n: n + 3] = y
        z[n + 3: n + 5] = reference
        w = z @ self._M
        u = float(self._law(w, math.sin, self._excitation))
        if not math.isfinite(u):
            bad = z[n: n + 5].tolist()
            np.nan_to_num(z[n: n + 5], copy=False, nan=0.0, posinf=0.0, neginf=0.0)
            raise NonFiniteInputError(f'{self.name}: non-finite input {bad}; state kept')
        tmax = self._tmax
        u = min(max(u, -tmax), tmax)
        if n:
            z[:n] = w[:n]
        z[n + 5] = u
        self._offset *= self._decay
        self.last_command = u
        if self._hooked:
            self._after_step(y, u)
        return u

    def _after_step(self, y, u):
        """Per-sample work after the command ``u`` for measurement ``y`` (hooked schemes)."""

    def _step_batch(self, y, reference):
        z = self._z
        n = self._n
        if z.shape[:-1] != y.shape[:-1]:
            raise ValueError(
                f'measurement: batch shape {y.shape} does not match the state '
                f'{z.shape[:-1]}; call reset() with a batch measurement first'
            )
        z[..., n: n + 3] = y
        z[..., n + 3: n + 5] = reference
        w = np.matmul(z[..., None, :], self._M)[..., 0, :]  # one z·M per row, in row order
        u = self._law(_columns(w), np.sin, 0.0)
        if not math.isfinite(float(np.sum(u))):  # NaN/inf anywhere makes the sum non-finite
            np.nan_to_num(z[..., n: n + 5], copy=False, nan=0.0, posinf=0.0, neginf=0.0)
            raise NonFiniteInputError(f'{self.name}: non-finite input in the batch; state kept')
        u = np.minimum(np.maximum(u, -self._tmax), self._tmax)  # np.clip is slow on small arrays
        z[..., :n] = w[..., :n]
        z[..., n + 5] = u
        self._offset = self._offset * self._decay
        self.last_command = u
        return u

    def compiled_form(self) -> 'CompiledForm':
        """
        Return the engine's arrays for a compiled sample loop (:class:`CompiledForm`).

        The loop runs the equations of :meth:`step` on them and hands the advanced state back
        with :meth:`set_compiled_state`; the work vector is the scheme's own (not a copy).
        """
        return CompiledForm(
            self._M, self._z, self._n,
            (float(self._gravity), self._mgl, self._tmax, self._decay), self._offset,
        )

    def set_compiled_state(self, z, offset, last_command):
        """
        Take the state a compiled loop advanced.

        Parameters
        ----------
        z : ndarray, shape (n + 6,) or (V, n + 6)
            The work vector(s) ``[p, v, u_prev]``.
        offset : float or ndarray, shape (V,)
            The bumpless-transfer offset, N·m.
        last_command : float or ndarray, shape (V,)
            The last command sent, N·m.

        """
        self._z = np.ascontiguousarray(z, dtype=float)
        self._offset = offset
        self.last_command = last_command

    @property
    def _last_v(self):
        return self._z[..., self._n: self._n + 5]

    @property
    def state(self) -> np.ndarray:
        """Return the controller's internal state ``x = p + E u_prev`` (a new array)."""
        n, z = self._n, self._z
        if z.ndim == 1:  # checked every sample by the safety layer: the fewest array operations
            return z[:n] + self._E * float(z[n + 5]) if n else np.zeros(0)
        return z[..., :n] + self._E * z[..., n + 5: n + 6]

    def linear_form(self):
        """
        Return the linear discrete controller ``(A_l, B_l, C_l, D_l)`` for closed-loop analysis.

        Inputs ``v = [φ_m, φ̇_m, a_m, φ_des, φ̇_des]``, output ``u``; ``sin`` linearised.
        """
        return self.core.linearised(self._mgl)


def _columns(w):
    """Return work rows with their columns first: ``w[k]`` is column k, one row or a batch."""
    if w.ndim <= 2:
        return w.T  # a view, where np.moveaxis costs microseconds per sample
    return np.moveaxis(w, -1, 0)


def _inputs(measurement, reference):
    y = np.asarray(measurement, dtype=float)
    if y.shape[-1:] != (3,):
        raise ValueError(f'measurement: expected shape (3,) or (V, 3), got {y.shape}')
    r = np.asarray(reference, dtype=float)
    if r.shape[-1:] != (2,):
        raise ValueError(f'reference: expected shape (2,) or (V, 2), got {r.shape}')
    if r.shape[:-1] != y.shape[:-1]:
        r = np.broadcast_to(r, y.shape[:-1] + (2,))
    return np.concatenate([y, r], axis=-1)
