"""
The mounting settings of a node that reads or writes IMU messages.

The balance plane and how the IMU sits on the torso.

:class:`MountingSettings` declares each setting once (unit, allowed values, description):
the nodes' ROS parameters (``plane`` and ``imu.*``), the command line's ``--plane`` and
``--imu-*`` options and the generated parameter files and tables are made from it;
:meth:`MountingSettings.mounting` builds the :class:`~flexbalance.imu.frames.ImuMounting`.
"""

from __future__ import annotations

from dataclasses import dataclass

from .frames import AXES, ImuFrameError, ImuMounting
from ..topics import PLANE_TORQUE_AXIS
from ..units import check_fields, param

# the one setting of the plane outside the ``imu.`` group of ROS parameters
TOP_LEVEL = ('plane',)


@dataclass(frozen=True)
class MountingSettings:
    """The balance plane and the IMU's mounting, as a node's parameters give them."""

    plane: str = param(
        'frontal',
        '',
        "balance plane: 'frontal' (roll about x) or 'sagittal' (pitch about y)",
        choices=tuple(PLANE_TORQUE_AXIS),
    )
    axis: str = param(
        '',
        '',
        "IMU axis the plane's rotation is about: 'x', 'y', 'z'; empty = x for frontal, y for "
        'sagittal',
        choices=('',) + tuple(AXES),
    )
    sign: int = param(
        1,
        '',
        '+1 if a positive model angle is a positive rotation about imu.axis, -1 if negative '
        '(e.g. IMU turned 180 deg about z)',
        -1,
        1,
        choices=(1, -1),
    )
    up_axis: str = param(
        'z', '', 'IMU axis pointing along the torso away from the joint', choices=tuple(AXES)
    )
    remove_gravity: bool = param(
        True,
        '',
        'decode a_m = f·t + g sin(phi_m) (the IMU reports specific force incl. gravity)',
    )

    def __post_init__(self):
        check_fields(self, ImuFrameError, parameter_prefix)

    def mounting(self, length: float, gravity: float) -> ImuMounting:
        """
        Return the :class:`ImuMounting` of these settings.

        Parameters
        ----------
        length : float
            Joint → IMU distance l, m.
        gravity : float
            g, m/s².

        """
        kwargs = {
            'sign': self.sign,
            'length': float(length),
            'gravity': float(gravity),
            'remove_gravity': self.remove_gravity,
            'up_axis': self.up_axis,
        }
        if self.axis:
            kwargs['axis'] = self.axis
        return ImuMounting.for_plane(self.plane, **kwargs)


def parameter_prefix(name: str) -> str:
    """Return the ROS prefix of the mounting setting ``name``: '' for the plane, else 'imu.'."""
    return '' if name in TOP_LEVEL else 'imu.'
