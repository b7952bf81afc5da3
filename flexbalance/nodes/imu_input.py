"""
The controller's IMU-input parameters: sample rate, driver conventions, tilt estimator.

Declared from the core dataclasses' field metadata (description, unit, range) where there is
one; :func:`imu_input_from_node` turns the values into the core objects the controller node
passes on: the plant designed at ``sample_rate``, the :class:`~flexbalance.imu.decoder.ImuDecoder`
settings and the tilt estimator (the stamp policy is declared with the safety settings).
docs/NODES.md ("Connecting a real IMU") has the table of driver conventions → parameters.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Callable, Optional

from rcl_interfaces.msg import ParameterType

from .ros_params import descriptor
from ..imu.decoder import DecoderConfig, FRAME_CONVENTIONS, ORIENTATION_SOURCES
from ..imu.frames import ImuFrameError
from ..imu.tilt import TiltEstimator, TiltSettings
from ..model.parameters import ParameterError, PlantParameters

SAMPLE_RATE_RANGE = (100.0, 1000.0)  # Hz: the rates the schemes are designed and tested at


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


def declare_imu_input_parameters(node, plant: PlantParameters) -> None:
    """Declare ``sample_rate``, ``orientation_source``, ``imu.*``, ``tilt.*`` (read-only)."""
    D, S, DA = (
        ParameterType.PARAMETER_DOUBLE,
        ParameterType.PARAMETER_STRING,
        ParameterType.PARAMETER_DOUBLE_ARRAY,
    )
    ro = {'read_only': True}
    node.declare_parameter(
        'sample_rate',
        1.0 / plant.sample_period,
        descriptor(
            "IMU rate the schemes are designed at; checked against the stamps' rate at start",
            'Hz',
            *SAMPLE_RATE_RANGE,
            type_=D,
            **ro,
        ),
    )
    node.declare_parameter(
        'orientation_source',
        DecoderConfig.orientation_source,
        descriptor(
            f'where phi_m comes from: {", ".join(ORIENTATION_SOURCES)} (message: refuse IMUs '
            'without orientation; estimate: the tilt estimator; auto: orientation if present)',
            type_=S,
            **ro,
        ),
    )
    node.declare_parameter(
        'imu.frame_convention',
        DecoderConfig.frame_convention,
        descriptor(
            f'{", ".join(FRAME_CONVENTIONS)}: ned = orientation w.r.t. north-east-down, '
            'vectors forward-right-down; auto = ned when header.frame_id ends in _ned',
            type_=S,
            **ro,
        ),
    )
    node.declare_parameter(
        'imu.mounting_rpy',
        list(DecoderConfig.mounting_rpy),
        descriptor(
            'rotation of the IMU frame in the torso frame (roll, pitch, yaw as in URDF)',
            'rad',
            type_=DA,
            **ro,
        ),
    )
    for f in fields(TiltSettings):
        md = f.metadata
        node.declare_parameter(
            f'tilt.{f.name}',
            float(f.default),
            descriptor(
                f'tilt estimator: {md["description"]}', md['unit'], md['min'], md['max'],
                type_=D, **ro,
            ),
        )


def imu_input_from_node(node, plant: PlantParameters, mounting) -> ImuInput:
    """
    Return the core objects from the declared parameters.

    Raises
    ------
    ParameterError
        Naming the parameter (a sample rate the plant cannot be designed at, an unknown
        convention, an estimator setting out of range).

    """
    g = lambda key: node.get_parameter(key).value  # noqa: E731
    rate = float(g('sample_rate'))
    lo, hi = SAMPLE_RATE_RANGE
    if not lo <= rate <= hi:
        raise ParameterError(f'sample_rate: must be in [{lo:g}, {hi:g}] Hz, got {rate:g}')
    try:
        design_plant = plant.replace(sample_period=1.0 / rate)
        decoder = DecoderConfig(
            g('orientation_source'), g('imu.frame_convention'), tuple(g('imu.mounting_rpy'))
        )
        settings = TiltSettings(**{f.name: g(f'tilt.{f.name}') for f in fields(TiltSettings)})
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


__all__ = ['ImuInput', 'SAMPLE_RATE_RANGE', 'declare_imu_input_parameters', 'imu_input_from_node']
