"""The plant: parameters, spine structure, linear design model, nonlinear plant, IMU errors."""

from .imu import ImuErrorModel
from .linear import (INPUT_NAMES, OUTPUT_NAMES, STATE_NAMES, LinearModel, linear_model,
                     linear_statespace, zoh)
from .parameters import (ImuParameters, ParameterError, PlantParameters, default_config_dir,
                         load_ros_parameters, natural_frequency, nominal_parameters)
from .nonlinear import ContinuousPlant
from .plant import FlexiblePendulum
from .structure import element, structure

__all__ = [
    "ContinuousPlant", "FlexiblePendulum", "ImuErrorModel", "ImuParameters", "LinearModel", "ParameterError",
    "PlantParameters", "INPUT_NAMES", "OUTPUT_NAMES", "STATE_NAMES", "default_config_dir",
    "element", "linear_model", "linear_statespace", "load_ros_parameters", "natural_frequency",
    "nominal_parameters", "structure", "zoh",
]
