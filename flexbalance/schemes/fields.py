"""
The parameter fields the schemes share: one declaration of each unit, range and tuning box.

A scheme passes its default and what the field means for it (``'the IMU angle error'``); the
unit, the bounds and the box ``flexbalance tune`` searches are the same for every scheme.
"""

from __future__ import annotations

from ..units import param


def _field(default, unit: str, description: str, tune_bounds, tune_scale: str, **bounds):
    """Return a field, offered to the tuner in ``tune_bounds`` (``None``: not tuned)."""
    return param(
        default,
        unit,
        description,
        **bounds,
        tunable=tune_bounds is not None,
        tune_bounds=tune_bounds,
        tune_scale=tune_scale,
    )


def proportional_gain(default: float, error: str):
    """Return a ``k_p`` field (N·m/rad) with ``default``, the gain on ``error``."""
    description = f'proportional gain on {error}'
    return _field(default, 'N·m/rad', description, (500.0, 30000.0), 'log', minimum=0.0,
                  maximum=1.0e5)


def derivative_gain(default: float, error: str):
    """Return a ``k_d`` field (N·m·s/rad) with ``default``, the gain on ``error``."""
    description = f'derivative gain on {error}'
    return _field(default, 'N·m·s/rad', description, (50.0, 5000.0), 'log', minimum=0.0,
                  maximum=1.0e4)


def acceleration_gain(default: float, acceleration: str):
    """Return a ``k_a`` field (N·m·s²/m) with ``default``, the feedback of ``acceleration``."""
    description = f'gain of the negative feedback of {acceleration}'
    return _field(default, 'N·m·s²/m', description, (0.0, 60.0), 'linear', minimum=0.0,
                  maximum=1.0e3)


def filter_frequencies(default: tuple, description: str, tune_bounds=None):
    """Return a field of filter frequencies (rad/s, > 0), tuned in ``tune_bounds`` if given."""
    return _field(default, 'rad/s', description, tune_bounds, 'linear', minimum=0.0,
                  exclusive_minimum=True)


def damping_ratios(default: tuple, description: str, tune_bounds=None):
    """Return a field of filter damping ratios (0 < D ≤ 10), tuned (log) in ``tune_bounds``."""
    scale = 'linear' if tune_bounds is None else 'log'
    return _field(default, '1', description, tune_bounds, scale, minimum=0.0, maximum=10.0,
                  exclusive_minimum=True)
