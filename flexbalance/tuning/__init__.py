"""
Robust fixed-structure tuning of any scheme against declarative goals (docs/TUNING.md).

``flexbalance tune SCHEME`` from the command line; from Python::

    from flexbalance.tuning import load_goals, PlantSet, tune, variant_set
    plants = PlantSet.from_mapping(variant_set('spec', nominal_parameters()))
    result = tune('pd_notch', load_goals(), plants)
"""

from .goals import Goal, GoalError, GoalSet, load_goals
from .linear_evaluation import MEASURES, PlantSet
from .parameters import ParameterSpace
from .search import SearchSettings
from .tuner import tune, tune_to_directory, TuneResult
from .variants import variant_set

__all__ = [
    'Goal',
    'GoalError',
    'GoalSet',
    'MEASURES',
    'ParameterSpace',
    'PlantSet',
    'SearchSettings',
    'TuneResult',
    'load_goals',
    'tune',
    'tune_to_directory',
    'variant_set',
]
