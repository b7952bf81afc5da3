"""
The controller node's parameters: declared from dataclasses, read back into them.

Each setting is described once, in a dataclass made with
:func:`~flexbalance.units.param` (unit, description, range): :class:`ControllerSettings`
here, and the safety layer's :class:`~flexbalance.safety.checks.PhysicalBounds` (``limits.*``),
:class:`~flexbalance.safety.stamps.StampPolicy` (``stamps.*``) and
:class:`~flexbalance.safety.checks.SafetyConfig` (top level).  The ROS descriptors are generated
from
them (:mod:`.ros_params`); the dataclasses validate the values.
"""

from __future__ import annotations

from dataclasses import dataclass

from .imu_input import declare_imu_input_parameters
from .ros_params import (
    dataclass_from_node,
    declare_dataclass,
    declare_mounting_parameters,
    declare_scheme_parameters,
    scheme_parameters_from_values,
    scheme_values_from_node,
    unknown_parameter_names,
)
from .runner import declare_process_parameters
from ..model.parameters import (
    default_config_dir,
    load_ros_parameters,
    nominal_parameters,
    ParameterError,
    PlantParameters,
)
from ..safety.checks import COMMAND_TIMEOUT_ACTIONS, PhysicalBounds, SafetyConfig
from ..safety.sources import source_switch_param, trusted_source_param
from ..safety.stamps import StampPolicy
from ..schemes.base import SchemeParameterError
from ..schemes.registry import scheme_class, scheme_names
from ..simulation.excitation import ExcitationSettings
from ..tuning.stability import check_stable_with_margin
from ..units import check_fields, param

# why use_sim_time cannot change at run time (docs/NODES.md)
USE_SIM_TIME_FIXED = (
    'use_sim_time: fixed at start (the stamp checks and the IMU watchdog count on one clock '
    'for the life of the node); restart the controller to change it'
)


@dataclass(frozen=True)
class ControllerSettings:
    """The controller node's own parameters (scheme gains and safety limits aside)."""

    # writable: set at run time (ros2 param set); every other setting here is read-only
    scheme: str = param(
        'pd_plus', '', f'active balance scheme; one of {", ".join(scheme_names())}',
        writable=True,
    )
    plant_config: str = param(
        '', '', 'plant parameter file the schemes are designed for; empty = installed '
        'config/plant.yaml'
    )
    timeout: float = param(
        0.1, 's', 'no valid IMU sample for this long → timeout_action', 0.001, 60.0,
        writable=True,
    )
    timeout_action: str = param(
        'zero', '', "on IMU timeout: 'zero' torque or 'hold' the last command",
        choices=COMMAND_TIMEOUT_ACTIONS, writable=True,
    )
    frame_id: str = param('base_link', '', 'header.frame_id of the command')
    diagnostics_period: float = param(
        0.5, 's', 'period of /diagnostics messages', 0.05, 60.0
    )
    imu_frame_id: str = param(
        '', '', 'expected header.frame_id of the IMU messages; others are rejected; empty = any'
    )
    imu_source: str = trusted_source_param('IMU publisher', 'Samples')
    imu_source_timeout: float = source_switch_param('IMU publisher')
    max_imu_publishers: int = param(
        1,
        '',
        'only where the per-sample source check is unavailable: more publishers than this on '
        'the IMU topic → safe state (timeout_action) until they are gone; 0 = no check',
        0,
        1000,
    )
    fallback_scheme: str = param('pd_plus', '', 'safe scheme run after a scheme fault')
    fallback_preset: str = param(
        'nominal', '', "preset of the fallback scheme ('' = its default preset)"
    )
    strict_parameters: bool = param(
        True, '', 'refuse to start when an override (params file, -p) names no declared parameter'
    )

    def __post_init__(self):
        check_fields(self, ParameterError)
        for name in ('frame_id', 'imu_frame_id'):
            if '\0' in getattr(self, name):  # a ROS string ends at a NUL: rclpy would cut it
                raise ParameterError(f'{name}: must not hold a NUL character')


def load_plant(path: str, plane: str):
    """
    Return the plant parameters the schemes are designed for, and where they came from.

    Frontal: section ``plant`` of ``path`` (default ``config/plant.yaml``).  Sagittal: section
    ``plant_sagittal`` if the file has one, else the nominal (frontal) constants — the source
    gives no sagittal data.
    """
    path = path or str(default_config_dir() / 'plant.yaml')
    section = 'plant' if plane == 'frontal' else 'plant_sagittal'
    try:
        return PlantParameters.from_dict(load_ros_parameters(path, section)), f'{path} [{section}]'
    except ParameterError:
        if plane == 'frontal':
            raise
        return nominal_parameters(), f"nominal constants (no '{section}' section in {path})"


def declare_controller_parameters(node, plant: PlantParameters | None = None):
    """
    Declare every controller parameter on ``node`` and check the overrides for typos.

    Parameters
    ----------
    node : rclpy.node.Node
        The controller node, before anything else is declared on it.
    plant : PlantParameters, optional
        The design plant given directly; by default loaded from ``plant_config``.

    Returns
    -------
    (ControllerSettings, PlantParameters, str)
        The settings, the design plant and where it came from.

    Raises
    ------
    ParameterError
        An override naming no parameter (with ``strict_parameters``), an invalid setting.

    """
    declare_dataclass(node, ControllerSettings)
    declare_mounting_parameters(node)
    if plant is None:
        plant, source = load_plant(
            node.get_parameter('plant_config').value, node.get_parameter('plane').value
        )
    else:
        source = 'the caller'
    declare_imu_input_parameters(node, plant)
    declare_dataclass(node, PhysicalBounds(), 'limits.')
    declare_dataclass(node, StampPolicy(), 'stamps.')
    declare_dataclass(node, SafetyConfig())  # its bounds and stamps: the two lines above
    declare_dataclass(node, ExcitationSettings(), 'excitation.')
    declare_scheme_parameters(node)
    declare_process_parameters(node)
    unknown = unknown_parameter_names(node)
    if unknown:
        text = f'controller: unknown parameter(s) {", ".join(unknown)}'
        if node.get_parameter('strict_parameters').value:
            raise ParameterError(text)
        node.get_logger().warn(text + ' (ignored)')
    return dataclass_from_node(node, ControllerSettings), plant, source


def safety_config_from_node(node) -> SafetyConfig:
    """
    Return the safety layer's configuration from the node's parameters.

    Raises
    ------
    SafetyError
        Naming the field.

    """
    return dataclass_from_node(
        node,
        SafetyConfig,
        bounds=dataclass_from_node(node, PhysicalBounds, 'limits.'),
        stamps=dataclass_from_node(node, StampPolicy, 'stamps.'),
    )


class SchemeBuilder:
    """
    Designs schemes from the node's ``<scheme>.<field>`` parameters (and proposed changes).

    Every scheme it builds is refused unless stable on the design plant with the stated
    margin (:func:`~flexbalance.tuning.stability.check_stable_with_margin`): gains that would
    make the robot fall never run, at start-up or at run time.

    Parameters
    ----------
    node : rclpy.node.Node
        Where the scheme parameters are declared.
    plant : PlantParameters
        The design plant (at the IMU's sample rate).
    fallback_scheme, fallback_preset : str
        The scheme run after a scheme fault, and its preset ('' = its default).

    """

    def __init__(self, node, plant: PlantParameters, fallback_scheme: str, fallback_preset: str):
        self.node, self.plant = node, plant
        self._fallback = (fallback_scheme, fallback_preset or None)

    def fallback(self):
        """Return a new fallback scheme (checked once, by :meth:`check_at_start`)."""
        name, preset = self._fallback
        cls = scheme_class(name)
        return cls(self.plant, cls.preset_parameters(preset))

    def check_at_start(self, overrides) -> None:
        """
        Refuse a start whose fallback, or any scheme given gains at launch, would not balance.

        ``overrides``: the names of the parameters given at launch (params files, ``-p``).

        Raises
        ------
        SchemeParameterError
            Naming the scheme and the figure.

        """
        check_stable_with_margin(self.fallback())
        named = {k.split('.', 1)[0] for k in overrides if '.' in k} & set(scheme_names())
        for name in sorted(named):
            self.build(name, {})

    def build(self, name: str, proposed):
        """Design scheme ``name`` from the node's values overlaid with ``proposed``."""
        values = scheme_values_from_node(self.node, name)
        values.update({k: v for k, v in proposed.items() if k.startswith(f'{name}.')})
        cls = scheme_class(name)
        params = scheme_parameters_from_values(name, values)
        try:
            scheme = cls(self.plant, params)
        except SchemeParameterError as exc:  # a failed design: name the ROS parameter
            text = str(exc)
            raise SchemeParameterError(
                text if text.startswith(f'{name}.') else f'{name}.{text}'
            ) from None
        check_stable_with_margin(scheme)
        return scheme

    def candidate(self, proposed, current: str, fallback_active: bool):
        """
        Return the scheme a parameter change asks for (designed), or None if it needs none.

        Every touched scheme is trial-designed, the inactive ones too, so a bad gain is refused
        now; the running scheme is rebuilt when it is named, its gains change, or (after a
        fault) to restore it from the fallback.

        Raises
        ------
        SchemeParameterError, ParameterError, ValueError
            Naming the parameter.

        """
        name = proposed.get('scheme', current)
        scheme_class(name)  # unknown name → the reason lists the valid ones
        touched = {k.split('.', 1)[0] for k in proposed if '.' in k} & set(scheme_names())
        for other in sorted(touched - {name}):
            self.build(other, proposed)
        if name != current or name in touched or fallback_active:
            return self.build(name, proposed)
        return None
