"""
The controller's IMU-input parameters: sample rate, driver conventions, tilt estimator.

Declared from the ``param()`` fields of :class:`DesignInput` (the design rate, and ``g`` and
``l`` with the design plant's values as defaults), the decoder's
:class:`~flexbalance.imu.decoder.DecoderConfig` and the estimator's
:class:`~flexbalance.imu.tilt.TiltSettings`; :func:`imu_input_from_node` turns the values into
the core objects the controller node passes on: the plant designed at ``sample_rate``, the
:class:`~flexbalance.imu.decoder.ImuDecoder` settings and the tilt estimator (the stamp policy
is declared with the safety settings).
docs/NODES.md ("Connecting a real IMU") has the table of driver conventions → parameters.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

from .ros_params import dataclass_declarations, dataclass_from_node
from ..imu.decoder import decoder_prefix, DecoderConfig
from ..imu.frames import ImuFrameError
from ..imu.tilt import TiltEstimator, TiltSettings
from ..model.parameters import ParameterError, PlantParameters
from ..units import check_fields, param


@dataclass(frozen=True)
class DesignInput:
    """The rate the schemes are designed at; the plant's ``g`` and ``l`` the decoder uses."""

    sample_rate: float = param(
        1.0 / PlantParameters.sample_period,
        'Hz',
        "IMU rate the schemes are designed at; checked against the stamps' rate at start",
        100.0,
        1000.0,
    )
    gravity: float = param(
        PlantParameters.gravity,
        'm/s²',
        'g used to remove gravity from the specific force',
        0.0,
        100.0,
    )
    length: float = param(
        PlantParameters.length,
        'm',
        'distance joint → IMU (centripetal term; only used when encoding)',
        0.0,
        10.0,
    )

    def __post_init__(self):
        check_fields(self, ParameterError, design_prefix)

    @classmethod
    def of(cls, plant: PlantParameters) -> 'DesignInput':
        """Return the values of the design plant ``plant``: the node's defaults."""
        return cls(1.0 / plant.sample_period, plant.gravity, plant.length)


def design_prefix(name: str) -> str:
    """Return the ROS prefix of the :class:`DesignInput` field ``name``: 'imu.' for the length."""
    return 'imu.' if name == 'length' else ''


@dataclass(frozen=True)
class ImuInput:
    """
    What the controller node needs from these parameters.

    Attributes
    ----------
    plant : PlantParameters
        The design plant with ``sample_period = 1 / sample_rate``.
    decoder : DecoderConfig
    make_tilt : callable () -> TiltEstimator, or None
        None when the angle always comes from the message (``orientation_source: message``)
        or the driver removed gravity (nothing to estimate from).

    """

    plant: PlantParameters
    decoder: DecoderConfig
    make_tilt: Optional[Callable[[], TiltEstimator]]


def imu_input_declarations(plant: PlantParameters):
    """Return ``[(ros_name, value, descriptor)]`` of the IMU input, read-only, in their order."""
    return (
        dataclass_declarations(DesignInput.of(plant), design_prefix)
        + dataclass_declarations(DecoderConfig, decoder_prefix)
        + dataclass_declarations(TiltSettings, 'tilt.', label='tilt estimator: ')
    )


def declare_imu_input_parameters(node, plant: PlantParameters) -> None:
    """Declare ``sample_rate``, ``gravity``, ``orientation_source``, ``imu.*``, ``tilt.*``."""
    for name, value, d in imu_input_declarations(plant):
        node.declare_parameter(name, value, d)


def imu_input_from_node(node, plant: PlantParameters, mounting) -> ImuInput:
    """
    Return the core objects from the declared parameters.

    Raises
    ------
    ParameterError
        Naming the parameter (a sample rate the plant cannot be designed at, an unknown
        convention, an estimator setting out of range).

    """
    try:
        rate = dataclass_from_node(node, DesignInput, design_prefix).sample_rate
        design_plant = plant.replace(sample_period=1.0 / rate)
        decoder = dataclass_from_node(node, DecoderConfig, decoder_prefix)
        settings = dataclass_from_node(node, TiltSettings, 'tilt.')
    except (ImuFrameError, ValueError) as exc:
        raise ParameterError(str(exc)) from None
    if decoder.orientation_source == 'estimate' and not mounting.remove_gravity:
        raise ParameterError(
            'orientation_source: estimate needs gravity in linear_acceleration, but '
            'imu.remove_gravity is false (the driver removed it)'
        )

    def make_tilt():
        return TiltEstimator(
            settings, design_plant.sample_period, mounting.length, mounting.gravity
        )

    return ImuInput(
        design_plant,
        decoder,
        make_tilt if decoder.orientation_source != 'message' and mounting.remove_gravity else None,
    )


__all__ = [
    'DesignInput',
    'declare_imu_input_parameters',
    'imu_input_declarations',
    'imu_input_from_node',
    'ImuInput',
]
