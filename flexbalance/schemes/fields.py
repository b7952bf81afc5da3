"""
The parameter fields the schemes share: one declaration of each unit, range and tuning box.

A scheme passes its default and what the field means for it (``'the IMU angle error'``); the
unit, the bounds and the box ``flexbalance tune`` searches are the same for every scheme.
"""

from __future__ import annotations

from ..units import param


def _gain(default: float, unit: str, description: str, maximum: float, tune_bounds, tune_scale):
    """Return a non-negative tunable gain field."""
    return param(
        default,
        unit,
        description,
        minimum=0.0,
        maximum=maximum,
        tunable=True,
        tune_bounds=tune_bounds,
        tune_scale=tune_scale,
    )


def proportional_gain(default: float, error: str):
    """Return a ``k_p`` field (N·m/rad) with ``default``, the gain on ``error``."""
    description = f'proportional gain on {error}'
    return _gain(default, 'N·m/rad', description, 1.0e5, (500.0, 30000.0), 'log')


def derivative_gain(default: float, error: str):
    """Return a ``k_d`` field (N·m·s/rad) with ``default``, the gain on ``error``."""
    description = f'derivative gain on {error}'
    return _gain(default, 'N·m·s/rad', description, 1.0e4, (50.0, 5000.0), 'log')


def acceleration_gain(default: float, acceleration: str):
    """Return a ``k_a`` field (N·m·s²/m) with ``default``, the feedback of ``acceleration``."""
    description = f'gain of the negative feedback of {acceleration}'
    return _gain(default, 'N·m·s²/m', description, 1.0e3, (0.0, 60.0), 'linear')


def filter_frequencies(default: tuple, description: str, tune_bounds=None):
    """Return a field of filter frequencies (rad/s, > 0), tuned in ``tune_bounds`` if given."""
    return param(
        default,
        'rad/s',
        description,
        minimum=0.0,
        exclusive_minimum=True,
        tunable=tune_bounds is not None,
        tune_bounds=tune_bounds,
    )


def damping_ratios(default: tuple, description: str, tune_bounds=None):
    """Return a field of filter damping ratios (0 < D ≤ 10), tuned (log) in ``tune_bounds``."""
    return param(
        default,
        '1',
        description,
        minimum=0.0,
        maximum=10.0,
        exclusive_minimum=True,
        tunable=tune_bounds is not None,
        tune_bounds=tune_bounds,
        tune_scale='linear' if tune_bounds is None else 'log',
    )
