"""The plant: parameters, spine structure, linear design model, nonlinear plant, IMU errors."""

from .imu import ImuErrorModel
from .linear import (
    linear_model,
    linear_statespace,
    LinearModel,
    OUTPUT_NAMES,
    PLANT_INPUT_NAMES,
    STATE_NAMES,
    zoh,
)
from .nonlinear import ContinuousPlant
from .parameters import (
    default_config_dir,
    ImuParameters,
    load_ros_parameters,
    natural_frequency,
    nominal_parameters,
    ParameterError,
    PlantParameters,
)
from .plant import FlexiblePendulum
from .structure import element, structure

__all__ = [
    'ContinuousPlant',
    'FlexiblePendulum',
    'ImuErrorModel',
    'ImuParameters',
    'LinearModel',
    'ParameterError',
    'PlantParameters',
    'PLANT_INPUT_NAMES',
    'OUTPUT_NAMES',
    'STATE_NAMES',
    'default_config_dir',
    'element',
    'linear_model',
    'linear_statespace',
    'load_ros_parameters',
    'natural_frequency',
    'nominal_parameters',
    'structure',
    'zoh',
]
