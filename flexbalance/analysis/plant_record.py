"""
Checks of a closed-loop recording for identification, and its start transient (docs/IDENTIFY.md).

:func:`check_recording` refuses a recording that cannot identify the plant;
:func:`start_transient` finds the record's loud start, which is left out.

A recording often starts away from the balanced state — the robot released upright while its
IMU, tilted on its mount, reports an angle, or any initial error — and the controller's catch
is then a command many times larger than the rest of the record, and the spine rings after
it.  The model is linear and right only to first order: where the record is that loud, what
the model lacks (an unmodelled mode, a sensor delay) weighs more than everything else the
record holds, and the estimates move.  So the record's loud start is left out, judged on the
record's own signals (the command and the IMU's, each against its level in the rest of the
record), whatever the excitation and the controller.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np


class IdentificationRefused(ValueError):
    """The recording cannot give a trustworthy model; the message says why and what to record."""


def check_recording(y, u, dt, torque_max, settings, what='the recording'):
    """
    Refuse a recording that cannot identify the plant (:class:`IdentificationRefused`).

    Parameters
    ----------
    y : ndarray, shape (N, 3)
        Measured ``(φ_m, φ̇_m, a_m)``.
    u : ndarray, shape (N,)
        Commanded torque, N·m.
    dt : float
        Sample period, s.
    torque_max : float
        Actuator limit, N·m.
    settings : IdentifySettings
        The limits (duration, fall angle, saturated fraction).
    what : str
        Names the span checked in the messages.

    """
    n = len(u)
    duration = n * dt
    if duration < settings.min_duration_s:
        raise IdentificationRefused(
            f'too short: {what} lasts {duration:.1f} s, at least {settings.min_duration_s:g} s '
            f'are needed; record 60 s of excitation (excitation.duration_s: 60)'
        )
    bad = ~np.all(np.isfinite(y), axis=1) | (np.abs(y[:, 0]) > settings.fall_angle_rad)
    if np.any(bad):
        k = int(np.argmax(bad))
        raise IdentificationRefused(
            f'a fall: |φ_m| passed {math.degrees(settings.fall_angle_rad):.0f}° (or the IMU '
            f'is not finite) at t = {k * dt:.3f} s of {what}; record a run the controller '
            f'balances throughout (lower excitation.rms_nm, or a more robust scheme)'
        )
    saturated = float(np.mean(np.abs(u) >= torque_max * (1.0 - 1e-9)))
    if saturated > settings.saturated_fraction_max:
        raise IdentificationRefused(
            f'saturated: the command is at ±T_max = {torque_max:g} N·m in '
            f'{100 * saturated:.2f} % of {what} (at most '
            f'{100 * settings.saturated_fraction_max:.2f} %); the plant is not linear there — '
            f'record with a smaller excitation.rms_nm or a gentler scheme'
        )


@dataclass(frozen=True)
class StartTransient:
    """
    Where a record's loud start ends.

    Attributes
    ----------
    samples : int
        Samples left out at the start.
    level_nm : float
        The record's typical command level: the median over blocks of the command's RMS about
        its median, N·m.
    peak_nm : float
        The command's largest block RMS in the part left out (0 when nothing is), N·m.

    """

    samples: int
    level_nm: float
    peak_nm: float

    def as_dict(self, dt) -> dict:
        """Plain-Python summary for ``identify.json`` (``dt`` the sample period, s)."""
        return {'left_out_s': self.samples * dt, 'command_level_nm': self.level_nm,
                'peak_nm': self.peak_nm}


def start_transient(signals, dt, block_s, level_ratio, quiet_s, max_fraction) -> StartTransient:
    """
    Return the start transient of a record's signals (the command and the IMU's).

    Each signal's RMS about its median is taken over blocks of ``block_s``; a block is loud
    when any signal's exceeds ``level_ratio`` times that signal's median block RMS.  The
    transient ends at the last loud block before the first span of ``quiet_s`` without one (a
    decaying catch rings, so a single quiet block does not end it); it is never longer than
    ``max_fraction`` of the record.  The IMU signals count too: the catch leaves the spine's
    lightly damped modes ringing after the command has settled.

    Parameters
    ----------
    signals : ndarray, shape (N, k)
        The record's signals, each in its own unit; the first is the commanded torque, N·m.
    dt : float
        Sample period, s.
    block_s : float
        Block length, s.
    level_ratio : float
        A loud block's RMS over the median block's.
    quiet_s : float
        Quiet span that ends the transient, s.
    max_fraction : float
        Longest transient as a fraction of the record.

    """
    signals = np.asarray(signals, dtype=float).reshape(len(signals), -1)
    block = max(1, int(round(block_s / dt)))
    count = len(signals) // block
    if count < 2:
        return StartTransient(0, 0.0, 0.0)
    about = signals[:count * block] - np.median(signals, axis=0)
    rms = np.sqrt(np.mean(about.reshape(count, block, -1) ** 2, axis=1))
    level = np.median(rms, axis=0)
    loud = np.any(rms > level_ratio * level, axis=1)
    quiet_blocks = max(1, int(round(quiet_s / block_s)))
    longest = int(max_fraction * count)
    end = 0  # blocks of the transient
    for i in range(min(count, longest + 1)):
        if loud[i]:
            end = i + 1
        elif i - end + 1 >= quiet_blocks:
            break
    end = min(end, longest)
    peak = float(rms[:end, 0].max()) if end else 0.0
    return StartTransient(end * block, float(level[0]), peak)
