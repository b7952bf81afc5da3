"""
Goals and search ranges for a robot that is not LOLA.

SPEC §4's limits are LOLA's.  Where a limit is physical it is scaled to the robot
(:func:`robot_goals`): the impulse of SPEC §3 is sized to give the robot the same initial
angular rate as LOLA, ``T · w / I_0``, so its torque is SPEC's times ``I_0,robot / I_0,LOLA``
(``I_0 = I_CoG + m l²``).  The step (1°), its settling time and overshoot, the impulse's angle
limits and the bandwidth are limits on the motion and stay as they are.  A goals file that sets
``scenarios`` itself is taken as it is.

The search ranges of the fields that place a filter on a structural mode (a tunable tuple of
one ``rad/s`` entry per mode: ``notch_omega`` …) are derived from the box
(:func:`derived_ranges`): from :data:`RANGE_BELOW` times the lowest resonance the box allows to
:data:`RANGE_ABOVE` times its highest anti-resonance, so that a notch can sit on any identified
mode; a range the goals file gives for the field is kept.
"""

from __future__ import annotations

from dataclasses import fields, replace

import numpy as np

from .goals import GoalSet
from ..model.parameters import natural_frequency, nominal_parameters, PlantParameters
from ..simulation import impulse_scenario

RANGE_BELOW = 0.8  # lowest searched mode filter frequency / lowest resonance of the box
RANGE_ABOVE = 1.25  # highest searched mode filter frequency / highest anti-resonance of it
MODE_FIELD_UNIT = 'rad/s'


def scaled_scenarios(plant: PlantParameters, reference: PlantParameters = None) -> dict:
    """``{impulse_torque_nm}``: SPEC §3's impulse scaled to ``plant``'s I_0 (module docstring)."""
    reference = reference or nominal_parameters()
    spec_torque = impulse_scenario().amplitude
    return {'impulse_torque_nm': spec_torque * plant.inertia_joint / reference.inertia_joint}


def robot_goals(goals: GoalSet, plant: PlantParameters) -> GoalSet:
    """Return ``goals`` with the scenarios scaled to ``plant``, unless the file sets them."""
    if goals.scenarios:
        return goals
    return replace(goals, scenarios=scaled_scenarios(plant))


def mode_fields(cls):
    """Names of the scheme's tunable per-mode filter frequencies (see the module docstring)."""
    base = cls.preset_parameters(cls.default_preset)
    return [f.name for f in fields(base)
            if f.metadata.get('tunable') and f.metadata.get('unit') == MODE_FIELD_UNIT
            and isinstance(getattr(base, f.name), tuple)]


def mode_range(plant_box) -> tuple:
    """``(low, high)`` rad/s of the mode filter frequencies over ``plant_box``."""
    lowest = natural_frequency(np.array(plant_box.low['resonance_freqs_hz']),
                               np.array(plant_box.nominal.resonance_damping))
    highest = natural_frequency(np.array(plant_box.high['antiresonance_freqs_hz']),
                                np.array(plant_box.nominal.antiresonance_damping))
    return float(RANGE_BELOW * np.min(lowest)), float(RANGE_ABOVE * np.max(highest))


def derived_ranges(cls, plant_box, goals: GoalSet) -> GoalSet:
    """Return ``goals`` with the scheme's mode filter ranges derived from ``plant_box``."""
    given = dict(goals.parameters.get(cls.name) or {})
    low, high = mode_range(plant_box)
    for name in mode_fields(cls):
        if name not in given:
            given[name] = {'bounds': [low, high]}
    return replace(goals, parameters={**goals.parameters, cls.name: given})


def mode_placed_start(cls, plant: PlantParameters):
    """Return the default preset with its mode filters on ``plant``'s resonances (a start)."""
    base = cls.preset_parameters(cls.default_preset)
    omegas = tuple(float(w) for w in plant.resonance_omegas)
    return base.replace(**{name: omegas for name in mode_fields(cls)
                           if len(getattr(base, name)) == len(omegas)})


__all__ = ['RANGE_ABOVE', 'RANGE_BELOW', 'derived_ranges', 'mode_fields', 'mode_placed_start',
           'mode_range', 'robot_goals', 'scaled_scenarios']
