"""
An independent model of a robot balancing its flexible upper body, and the bag it records.

Written from SPEC §1 alone, without the package's model, simulator, IMU encoder or bag writer,
so that identification and tuning can be judged on recordings the package did not make:

* the rigid pendulum is nonlinear, ``I_0 φ̈ = m g l sin φ + τ + d − friction``;
* each section of the spine is realised here as a low-pass state ``q`` (``q̈ = ω_p²(v − q) −
  2 D_p ω_p q̇``) whose output is the numerator applied to it, ``y = q̈/ω_z² + 2 D_z q̇/ω_z +
  q`` — not the package's controllable canonical form; the angle, rate and acceleration the
  IMU sees come from the chain's derivatives, so ``a_m = l ÿ_s`` exactly;
* the actuator saturates, then lags (first order);
* the whole state is advanced by classical RK4 with sub-steps, the command held over each
  sample (ZOH), in a loop numba compiles (its plain-Python run is equal to the bit:
  test/test_independent_robot.py);
* the IMU adds SPEC's white noise, then quantises, and reports as a real IMU would
  (orientation quaternion, angular velocity, specific force with gravity, REP 145);
* a PD+ controller balances on what the IMU reports; an excitation (periodic multisine,
  chirp or PRBS) is added to its command before the clamp at ``T_max``.

Deliberate mismatches (:class:`Mismatch`): a fourth spine mode above the band, a one-sample
IMU delay, the IMU tilted on its mount, Coulomb friction at the joint, an actuator that
saturates below the command clamp.

:func:`record` returns the series; :func:`write_bag` writes them as rosbag2 MCAP with
``rosbags`` directly, as a robot's recorder would: ``/imu`` (``sensor_msgs/msg/Imu``),
``/command`` and optionally ``/excitation`` (``geometry_msgs/msg/WrenchStamped``, the torque
about x for the frontal plane), each stamped with the IMU sample it belongs to.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
import functools
import math
from pathlib import Path

import numba
import numpy as np

#: SPEC §1.5: noise variances and quantisation intervals of (φ_m, φ̇_m, a_m)
IMU_NOISE_VARIANCE = (5.7245e-9, 1.3231e-6, 1.6849e-3)
IMU_QUANTISATION = (1.7453e-4, 1.0e-12, 1.0e-5)


@dataclass(frozen=True)
class Robot:
    """
    A robot's physical parameters, field by field as ``PlantParameters`` names them (SI, Hz).

    Damped frequencies in Hz as SPEC §1.6 gives them.
    """

    gravity: float = 9.81
    mass: float = 60.885
    length: float = 0.9
    inertia_cog: float = 10.66
    resonance_freqs_hz: tuple = (9.8, 13.8, 15.7)
    resonance_damping: tuple = (0.015, 0.015, 0.015)
    antiresonance_freqs_hz: tuple = (11.0, 14.6, 16.5)
    antiresonance_damping: tuple = (0.015, 0.015, 0.015)
    torque_max: float = 120.0
    actuator_time_constant: float = 0.035
    sample_period: float = 0.001

    @property
    def inertia_joint(self) -> float:
        """``I_0 = I_CoG + m l²`` (kg·m²)."""
        return self.inertia_cog + self.mass * self.length ** 2

    def fields(self) -> dict:
        """Return the fields as a dict (the keys of ``PlantParameters``)."""
        return asdict(self)

    def plant_parameters(self, ideal_imu: bool = False):
        """Return the package's ``PlantParameters`` holding these values (data only)."""
        from flexbalance.model.parameters import ImuParameters, PlantParameters

        return PlantParameters(**self.fields(), imu=ImuParameters(ideal=ideal_imu))


#: Robot X: every field moved, all inside LOLA's ±20 % box (each anti-resonance as far from
#: the next resonance as LOLA's, about 1 Hz).
ROBOT_X = Robot(
    mass=66.0,
    length=0.94,
    inertia_cog=9.8,
    resonance_freqs_hz=(10.3, 13.4, 15.1),
    resonance_damping=(0.017, 0.013, 0.018),
    antiresonance_freqs_hz=(11.5, 14.3, 16.2),
    antiresonance_damping=(0.014, 0.017, 0.012),
    actuator_time_constant=0.038,
)

#: Robot F: far outside the box (mass −31 %, l −18 %, I_0 about half, first resonance 6.4 Hz).
ROBOT_F = Robot(
    mass=42.0,
    length=0.738,
    inertia_cog=5.5,
    resonance_freqs_hz=(6.4, 10.1, 13.2),
    resonance_damping=(0.02, 0.018, 0.022),
    antiresonance_freqs_hz=(7.2, 11.0, 14.3),
    antiresonance_damping=(0.017, 0.02, 0.025),
    actuator_time_constant=0.05,
)


@dataclass(frozen=True)
class Mismatch:
    """
    What makes the robot differ from the package's model (all off by default).

    Attributes
    ----------
    fourth_mode : tuple or None
        ``(f_p Hz, D_p, f_z Hz, D_z)`` of a fourth spine section, e.g. above the band.
    imu_delay_samples : int
        The IMU reports the sample this many periods old (the controller acts on it too).
    mount_tilt_rad : float
        The IMU turned by this angle about the plane's axis on its mount.
    coulomb_friction_nm : float
        Joint friction ``−F_c tanh(φ̇ / friction_rate_rad_s)`` (N·m).
    friction_rate_rad_s : float
        Rate over which the friction changes sign (rad/s; the tanh keeps RK4 smooth).
    actuator_limit_nm : float or None
        The actuator saturates here, below the controller's clamp at ``T_max`` (N·m).

    """

    fourth_mode: tuple | None = None
    imu_delay_samples: int = 0
    mount_tilt_rad: float = 0.0
    coulomb_friction_nm: float = 0.0
    friction_rate_rad_s: float = 0.005
    actuator_limit_nm: float | None = None


#: Every mismatch the package's model can absorb, at once, at the sizes the tests use: a fourth
#: spine mode above the band, a one-sample IMU delay (a model without it sees it as lag:
#: e^(−sτ)/(1 + sT) ≈ 1/(1 + s(T + τ)) at low frequency), a 1.5° mount tilt (an offset on
#: the angle), an actuator limit below the command clamp.
MODEL_MISMATCHES = Mismatch(
    fourth_mode=(38.0, 0.02, 42.0, 0.02),
    imu_delay_samples=1,
    mount_tilt_rad=math.radians(1.5),
    actuator_limit_nm=100.0,
)
#: All of :data:`MODEL_MISMATCHES` and joint friction, which the model has no term for: a
#: regularised Coulomb law, viscous (F_c / rate) at the balancing's small rates.
ALL_MISMATCHES = replace(MODEL_MISMATCHES, coulomb_friction_nm=0.5, friction_rate_rad_s=0.05)


@dataclass(frozen=True)
class Balancing:
    """
    The robot's PD+ balancing controller, acting on what its IMU reports.

    ``u = −K_P φ_m − K_D φ̇_m − (m g l)_c sin φ_m + r``, clamped at ``±T_max``; the gravity term
    uses the robot's own ``m g l`` unless ``gravity_term_nm_per_rad`` is given.
    """

    k_p: float = 1250.0
    k_d: float = 260.0
    gravity_term_nm_per_rad: float | None = None


@dataclass(frozen=True)
class ExcitationSignal:
    """
    The excitation torque added to the command.

    Attributes
    ----------
    kind : {'multisine', 'chirp', 'prbs', 'none'}
        Periodic multisine (random phases, flat amplitude on every line of ``period_s`` in the
        band), logarithmic chirp over the band, or a maximum-length binary sequence.
    rms_nm : float
        RMS (N·m).
    f_min_hz, f_max_hz : float
        Band (Hz); the PRBS clock is ``2.5 f_max``.
    duration_s : float
        Length of the excitation (s).
    period_s : float or None
        Multisine period (s; default the duration).
    seed : int
        Phases of the multisine.

    """

    kind: str = 'multisine'
    rms_nm: float = 3.0
    f_min_hz: float = 0.3
    f_max_hz: float = 30.0
    duration_s: float = 60.0
    period_s: float | None = None
    seed: int = 0

    def samples(self, dt: float) -> np.ndarray:
        """Return the excitation at ``t = k·dt`` over its duration (N·m)."""
        n = int(round(self.duration_s / dt))
        t = np.arange(n) * dt
        if self.kind == 'none':
            return np.zeros(n)
        if self.kind == 'multisine':
            x = _multisine(self, dt)
        elif self.kind == 'chirp':
            rate = math.log(self.f_max_hz / self.f_min_hz) / self.duration_s
            x = np.sin(2 * np.pi * self.f_min_hz * (np.exp(rate * t) - 1.0) / rate)
        elif self.kind == 'prbs':
            x = _prbs(n, max(1, int(round(1.0 / (2.5 * self.f_max_hz * dt)))), self.seed)
        else:
            raise ValueError(f'excitation kind: {self.kind!r}')
        return self.rms_nm * x / np.sqrt(np.mean(x ** 2))


@functools.lru_cache(maxsize=None)
def _multisine(signal: ExcitationSignal, dt: float) -> np.ndarray:
    """Return the unscaled multisine over the duration, made once per signal and period."""
    n = int(round(signal.duration_s / dt))
    t = np.arange(n) * dt
    period = signal.period_s or signal.duration_s
    lines = np.arange(1, int(signal.f_max_hz * period) + 1) / period
    lines = lines[lines >= signal.f_min_hz]
    phases = np.random.default_rng(signal.seed).uniform(0, 2 * np.pi, len(lines))
    x = np.zeros(n)
    for f, ph in zip(lines, phases):
        x += np.cos(2 * np.pi * f * t + ph)
    x.flags.writeable = False  # shared by every recording of the signal
    return x


def _prbs(n: int, hold: int, seed: int) -> np.ndarray:
    """±1 maximum-length sequence (15-bit LFSR, taps 15 and 14) held ``hold`` samples."""
    state = (seed * 7919 + 1) % (2 ** 15 - 1) or 1
    bits = np.empty(n // hold + 1)
    for i in range(len(bits)):
        new = ((state >> 14) ^ (state >> 13)) & 1
        state = ((state << 1) | new) & 0x7FFF
        bits[i] = 1.0 if new else -1.0
    return np.repeat(bits, hold)[:n]


def _sections(robot: Robot, mismatch: Mismatch):
    """Return per section ``(ω_p, D_p, ω_z, D_z)`` (rad/s): natural from damped frequencies."""
    rows = list(zip(robot.resonance_freqs_hz, robot.resonance_damping,
                    robot.antiresonance_freqs_hz, robot.antiresonance_damping))
    if mismatch.fourth_mode is not None:
        rows.append(tuple(mismatch.fourth_mode))
    return [
        (2 * math.pi * fp / math.sqrt(1 - dp * dp), dp,
         2 * math.pi * fz / math.sqrt(1 - dz * dz), dz)
        for fp, dp, fz, dz in rows
    ]


def _compiled(function):
    """Compile ``function`` with numba, cached on disk where a cache directory is writable."""
    try:
        return numba.njit(cache=True)(function)
    except RuntimeError:  # no writable cache location (numba raises when it finds none)
        return numba.njit(function)


class _Dynamics:
    """
    The robot's constants as the compiled right-hand side takes them.

    ``constants`` holds ``(I_0, m g l, T_act, F_c, friction rate)``; ``sections`` one row
    ``(ω_p, D_p, ω_z, D_z)`` per spine section.
    """

    def __init__(self, robot: Robot, mismatch: Mismatch):
        self.constants = np.array([robot.inertia_joint, robot.mass * robot.gravity * robot.length,
                                   robot.actuator_time_constant, mismatch.coulomb_friction_nm,
                                   mismatch.friction_rate_rad_s])
        self.mgl = self.constants[1]
        self.sections = np.array(_sections(robot, mismatch)).reshape(-1, 4)
        self.n_states = 3 + 2 * len(self.sections)  # τ, φ, φ̇, then (q, q̇) per section

    def derivative(self, x, u_applied, disturbance=0.0):
        """Return ``ẋ`` at state ``x`` with the saturated request ``u_applied``."""
        return _derivative(np.asarray(x, dtype=float), u_applied, disturbance, self.constants,
                           self.sections)

    def imu_view(self, x, u_applied, disturbance=0.0):
        """Return ``(y_s, ẏ_s, ÿ_s)``, the angle the IMU sees and its derivatives."""
        return _imu_view(np.asarray(x, dtype=float), u_applied, disturbance, self.constants,
                         self.sections)


@_compiled
def _derivative(x, u_applied, disturbance, constants, sections):
    """Return ``ẋ`` at state ``x`` with the saturated request ``u_applied``."""
    inertia, mgl, t_act, friction_nm, friction_rate = constants
    tau, phi, dphi = x[0], x[1], x[2]
    friction = friction_nm * math.tanh(dphi / friction_rate) if friction_nm else 0.0
    ddphi = (mgl * math.sin(phi) + tau + disturbance - friction) / inertia
    out = np.empty(len(x))
    out[0], out[1], out[2] = (u_applied - tau) / t_act, dphi, ddphi
    v = phi
    for i in range(len(sections)):
        wp, dp, wz, dz = sections[i]
        q, dq = x[3 + 2 * i], x[4 + 2 * i]
        ddq = wp * wp * (v - q) - 2 * dp * wp * dq
        out[3 + 2 * i], out[4 + 2 * i] = dq, ddq
        v = ddq / (wz * wz) + 2 * dz * dq / wz + q
    return out


@_compiled
def _imu_view(x, u_applied, disturbance, constants, sections):
    """Return ``(y_s, ẏ_s, ÿ_s)``, the angle the IMU sees and its derivatives."""
    v, dv, ddv = x[1], x[2], _derivative(x, u_applied, disturbance, constants, sections)[2]
    for i in range(len(sections)):
        wp, dp, wz, dz = sections[i]
        q, dq = x[3 + 2 * i], x[4 + 2 * i]
        ddq = wp * wp * (v - q) - 2 * dp * wp * dq
        d3q = wp * wp * (dv - dq) - 2 * dp * wp * ddq
        d4q = wp * wp * (ddv - ddq) - 2 * dp * wp * d3q
        v, dv, ddv = (ddq / wz ** 2 + 2 * dz * dq / wz + q,
                      d3q / wz ** 2 + 2 * dz * ddq / wz + dq,
                      d4q / wz ** 2 + 2 * dz * d3q / wz + ddq)
    return v, dv, ddv


@_compiled
def _rk4(x, u_applied, h, constants, sections):
    k1 = _derivative(x, u_applied, 0.0, constants, sections)
    k2 = _derivative(x + 0.5 * h * k1, u_applied, 0.0, constants, sections)
    k3 = _derivative(x + 0.5 * h * k2, u_applied, 0.0, constants, sections)
    k4 = _derivative(x + h * k3, u_applied, 0.0, constants, sections)
    return x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


@dataclass
class Recording:
    """
    What the robot did, sample by sample (``t = k·T_s``).

    Attributes
    ----------
    t : (n,) s
    reported : (n, 3)
        ``(φ, φ̇, a)`` as the IMU message decodes with the standard frontal mounting (noise,
        quantisation, delay and mount tilt included) — what the controller acted on.
    ideal : (n, 3)
        ``(y_s, ẏ_s, l ÿ_s)`` of the spine at the IMU, without any sensor error.
    command : (n,) N·m
        Total command, excitation included, clamped at ``±T_max``; it answers sample k.
    excitation : (n,) N·m
    phi : (n,) rad
        The rigid angle.
    specific_force : (n, 2) m/s²
        The accelerometer's components along the IMU's tangential and up axes, gravity included.

    """

    robot: Robot
    mismatch: Mismatch
    t: np.ndarray
    reported: np.ndarray
    ideal: np.ndarray
    command: np.ndarray
    excitation: np.ndarray
    phi: np.ndarray
    specific_force: np.ndarray
    saturated_fraction: float = 0.0
    info: dict = field(default_factory=dict)


@_compiled
def _quantise(value, step):
    return round(value / step) * step if step > 0 else value


def record(robot: Robot = ROBOT_X, mismatch: Mismatch = Mismatch(),
           balancing: Balancing = Balancing(), excitation: ExcitationSignal = ExcitationSignal(),
           lead_s: float = 1.0, tail_s: float = 0.5, seed: int = 1, ideal_sensor: bool = False,
           substeps: int = 2) -> Recording:
    """
    Run the robot balancing with the excitation added and return what it recorded.

    Parameters
    ----------
    robot, mismatch, balancing, excitation
        The robot, how it differs from the model, its controller, the excitation.
    lead_s, tail_s : float
        Balancing without excitation before and after it (s).
    seed : int
        The IMU noise generator's seed.
    ideal_sensor : bool
        No noise and no quantisation (delay and tilt still apply).
    substeps : int
        RK4 steps per sample.

    """
    dt = robot.sample_period
    exc = excitation.samples(dt)
    lead = int(round(lead_s / dt))
    n = lead + len(exc) + int(round(tail_s / dt))
    r = np.zeros(n)
    r[lead:lead + len(exc)] = exc
    dyn = _Dynamics(robot, mismatch)
    sigma = [0.0] * 3 if ideal_sensor else [math.sqrt(v) for v in IMU_NOISE_VARIANCE]
    quant = [0.0] * 3 if ideal_sensor else list(IMU_QUANTISATION)
    noise = np.random.default_rng(seed).standard_normal((n, 3))
    mgl_c = (balancing.gravity_term_nm_per_rad if balancing.gravity_term_nm_per_rad is not None
             else dyn.mgl)
    limit = robot.torque_max
    actuator_limit = mismatch.actuator_limit_nm or limit
    # the robot's sensor and controller: (tilt, g, l, K_P, K_D, (m g l)_c, T_max, limit, h)
    loop = np.array([mismatch.mount_tilt_rad, robot.gravity, robot.length, balancing.k_p,
                     balancing.k_d, mgl_c, limit, actuator_limit, dt / substeps])
    reported, ideal, force, u, phi = (np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 2)),
                                      np.zeros(n), np.zeros(n))
    saturated, fall = _run(r, noise, np.array(sigma), np.array(quant), loop,
                           mismatch.imu_delay_samples, substeps, dyn.constants, dyn.sections,
                           reported, ideal, force, u, phi)
    if fall >= 0:
        raise RuntimeError(f'the robot fell at t = {fall * dt:.3f} s')
    return Recording(robot, mismatch, np.arange(n) * dt, reported, ideal, u, r, phi, force,
                     saturated / n)


@_compiled
def _run(r, noise, sigma, quant, loop, delay, substeps, constants, sections,
         out_reported, out_ideal, out_force, out_u, out_phi):
    """
    Run the closed loop sample by sample into the ``out_`` arrays (:func:`record`).

    Return ``(saturated samples, the sample of the fall or −1)``.
    """
    tilt, g, length, k_p, k_d, mgl_c, limit, actuator_limit, h = loop
    n = len(r)
    x = np.zeros(3 + 2 * len(sections))
    u_held = 0.0
    history = np.empty((n, 5))
    saturated = 0
    for k in range(n):
        u_applied = max(-actuator_limit, min(actuator_limit, u_held))
        ys, dys, ddys = _imu_view(x, u_applied, 0.0, constants, sections)
        a_t, a_c = length * ddys, -length * dys * dys  # tangential, centripetal at the IMU
        theta = ys + tilt  # the sensor's orientation from upright
        # specific force (gravity included) along the sensor's tangential and up axes
        f_t = a_t * math.cos(tilt) - a_c * math.sin(tilt) - g * math.sin(theta)
        f_u = a_t * math.sin(tilt) + a_c * math.cos(tilt) + g * math.cos(theta)
        angle = _quantise(theta + sigma[0] * noise[k, 0], quant[0])
        rate = _quantise(dys + sigma[1] * noise[k, 1], quant[1])
        acc = _quantise(f_t + g * math.sin(theta) + sigma[2] * noise[k, 2], quant[2])
        # the message's tangential force decodes (gravity removed at ``angle``) to ``acc``
        history[k, 0], history[k, 1], history[k, 2] = angle, rate, acc
        history[k, 3], history[k, 4] = acc - g * math.sin(angle), f_u
        delayed = history[max(0, k - delay)]
        out_reported[k] = delayed[:3]
        out_force[k] = delayed[3:]
        out_ideal[k, 0], out_ideal[k, 1], out_ideal[k, 2] = ys, dys, length * ddys
        out_phi[k] = x[1]
        phi_m, dphi_m = delayed[0], delayed[1]
        u = -k_p * phi_m - k_d * dphi_m - mgl_c * math.sin(phi_m) + r[k]
        if abs(u) >= actuator_limit:
            saturated += 1
        u_held = max(-limit, min(limit, u))
        out_u[k] = u_held
        u_applied = max(-actuator_limit, min(actuator_limit, u_held))
        for _ in range(substeps):
            x = _rk4(x, u_applied, h, constants, sections)
        if not np.all(np.isfinite(x)) or abs(x[1]) > 1.0:
            return saturated, k
    return saturated, -1


def effective_actuator_time_constant(robot: Robot, mismatch: Mismatch,
                                     delay_removed: int = 0) -> float:
    """Return ``T_act`` plus the IMU delay not removed: the lag a model without it sees (s)."""
    missing = mismatch.imu_delay_samples - delay_removed
    return robot.actuator_time_constant + missing * robot.sample_period


def write_bag(rec: Recording, path, with_excitation: bool = True, start_ns: int = 1_000_000_000,
              latency_ns: int = 200_000) -> Path:
    """
    Write the recording as a rosbag2 MCAP bag, as a robot's recorder would (``rosbags`` only).

    ``/imu`` carries the noisy, quantised report (orientation about x, angular velocity about x,
    specific force along −y (tangential) and z (up)), stamped ``start_ns + k T_s``;
    ``/command`` the torque about x answering it (same stamp); ``/excitation`` (optional) the
    excitation added to that command.  Log times are the stamp plus ``latency_ns``.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores

    store = get_typestore(Stores.ROS2_JAZZY)
    types = store.types
    imu_t, wrench_t = 'sensor_msgs/msg/Imu', 'geometry_msgs/msg/WrenchStamped'
    Time, Header = types['builtin_interfaces/msg/Time'], types['std_msgs/msg/Header']
    Vector3, Quaternion = types['geometry_msgs/msg/Vector3'], types['geometry_msgs/msg/Quaternion']
    Imu, Wrench, WrenchStamped = types[imu_t], types['geometry_msgs/msg/Wrench'], types[wrench_t]
    cov = [np.zeros(9) for _ in range(3)]
    for c, var in zip(cov, IMU_NOISE_VARIANCE):
        c[0] = var
    cov[2][0], cov[2][4] = 0.0, IMU_NOISE_VARIANCE[2]  # the tangential axis is y
    zero = Vector3(x=0.0, y=0.0, z=0.0)

    def header(ns, frame):
        return Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000),
                      frame_id=frame)

    def wrench(ns, torque):
        return WrenchStamped(header=header(ns, 'base_link'),
                             wrench=Wrench(force=zero,
                                           torque=Vector3(x=float(torque), y=0.0, z=0.0)))

    path = Path(path)
    dt_ns = int(round(rec.robot.sample_period * 1e9))
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        c_imu = writer.add_connection('/imu', imu_t, typestore=store)
        c_cmd = writer.add_connection('/command', wrench_t, typestore=store)
        c_exc = (writer.add_connection('/excitation', wrench_t, typestore=store)
                 if with_excitation else None)
        for k in range(len(rec.t)):
            ns = start_ns + k * dt_ns
            angle, rate, _ = rec.reported[k]
            f_t, f_u = rec.specific_force[k]
            msg = Imu(
                header=header(ns, 'imu_link'),
                orientation=Quaternion(x=math.sin(0.5 * angle), y=0.0, z=0.0,
                                       w=math.cos(0.5 * angle)),
                orientation_covariance=cov[0],
                angular_velocity=Vector3(x=float(rate), y=0.0, z=0.0),
                angular_velocity_covariance=cov[1],
                linear_acceleration=Vector3(x=0.0, y=-float(f_t), z=float(f_u)),
                linear_acceleration_covariance=cov[2],
            )
            log = ns + latency_ns
            writer.write(c_imu, log, store.serialize_cdr(msg, imu_t))
            writer.write(c_cmd, log + 50_000,
                         store.serialize_cdr(wrench(ns, rec.command[k]), wrench_t))
            if c_exc is not None:
                writer.write(c_exc, log + 60_000,
                             store.serialize_cdr(wrench(ns, rec.excitation[k]), wrench_t))
    return path


def small_signal_model(robot: Robot, mismatch: Mismatch = Mismatch(), step: float = 1e-7):
    """
    Return ``(A, b, C)`` of the robot linearised about upright by finite differences.

    ``C`` maps the state and the input to ``(y_s, ẏ_s, l ÿ_s)``: its last column is the
    feedthrough of the request ``u`` (zero; ``u`` enters through the actuator lag).
    """
    dyn = _Dynamics(robot, mismatch)
    n = dyn.n_states
    a = np.zeros((n, n))
    c = np.zeros((3, n + 1))

    def outputs(x, u):
        ys, dys, ddys = dyn.imu_view(x, u)
        return np.array([ys, dys, robot.length * ddys])

    for j in range(n + 1):
        xp, xm = [0.0] * n, [0.0] * n
        up = um = 0.0
        if j < n:
            xp[j], xm[j] = step, -step
        else:
            up, um = step, -step
        deriv = (np.array(dyn.derivative(xp, up)) - np.array(dyn.derivative(xm, um))) / (2 * step)
        if j < n:
            a[:, j] = deriv
        else:
            b = deriv
        c[:, j] = (outputs(xp, up) - outputs(xm, um)) / (2 * step)
    return a, b, c


def frequency_response(robot: Robot, freqs_hz, mismatch: Mismatch = Mismatch()) -> np.ndarray:
    """Return ``(len(freqs), 3)``: the small-signal response from ``u`` to the IMU signals."""
    a, b, c = small_signal_model(robot, mismatch)
    out = []
    for f in np.atleast_1d(freqs_hz):
        s = 2j * np.pi * f
        x = np.linalg.solve(s * np.eye(len(b)) - a, b)
        out.append(c[:, :-1] @ x + c[:, -1])
    return np.array(out)


__all__ = [
    'ALL_MISMATCHES', 'Balancing', 'effective_actuator_time_constant', 'ExcitationSignal',
    'frequency_response', 'Mismatch', 'MODEL_MISMATCHES', 'record', 'Recording', 'Robot',
    'ROBOT_F', 'ROBOT_X', 'small_signal_model', 'write_bag',
]
