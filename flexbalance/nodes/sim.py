r"""
``sim`` executable: the plant and the metrics node in one process, on one executor.

On a small machine a user simulating the robot runs two processes, ``sim`` and
``controller`` — the shape of a robot (IMU driver + controller) — instead of three.  The
nodes are the same as in the ``plant`` and ``metrics`` executables; a params file holds a
``plant:`` and a ``metrics:`` section, ``-p`` applies to both, ``-p plant:seed:=3`` to one::

    ros2 run flexbalance sim --ros-args --params-file config/plant.yaml \\
        --params-file config/plant_node.yaml --params-file config/metrics.yaml -p scenario:=step

The metrics node takes the plant's samples by a call (:meth:`MetricsNode.take_samples_from`),
not over DDS: per sample the process then sends one message (``imu``, to the controller) and
takes one (``command``) instead of also delivering ``imu`` and ``imu_ideal`` to itself.

The process ends on SIGINT/SIGTERM, when the plant ran ``max_samples`` or when the metrics
node wrote its report (``exit_when_done``).
"""

from __future__ import annotations

from .metrics_node import MetricsNode
from .plant_node import PlantNode
from .runner import run_nodes


def main(args=None) -> int:
    """Run the plant and metrics nodes in one process; return the exit code."""
    return run_nodes(
        [PlantNode, MetricsNode],
        args=args,
        name='sim',
        connect=lambda plant, metrics: metrics.take_samples_from(plant),
    )


if __name__ == '__main__':
    raise SystemExit(main())
