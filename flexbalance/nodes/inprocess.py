"""
The plant, controller (and optionally metrics) nodes spun in one process, over real DDS.

For tests and the demo: :class:`InProcessLoop` builds the nodes in a private rclpy context,
schedules a scenario's reference and disturbance changes by stamp, runs the lockstep loop to
a given sample (so a test can act at an exact point), calls parameter services like
``ros2 param set`` does, and returns the run as a
:class:`~flexbalance.simulation.simulator.SimulationResult` — directly comparable with the
offline :func:`~flexbalance.simulation.simulator.simulate`.

    >>> from flexbalance.simulation import step_scenario
    >>> res = run_closed_loop_inprocess("pd_plus", step_scenario(), seed=0)   # doctest: +SKIP
"""

from __future__ import annotations

import time
from typing import Iterable, Mapping, Optional

from geometry_msgs.msg import WrenchStamped
import numpy as np
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.context import Context
from rclpy.experimental import EventsExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from . import qos
from .controller_node import ControllerNode
from .messages import ns_to_stamp, set_torque
from .plant_node import PlantNode
from .ros_params import to_ros_value
from ..model.parameters import PlantParameters
from ..runtime.plant_loop import Recorder
from ..schemes.base import Scheme
from ..simulation.scenarios import Scenario
from ..simulation.simulator import SimulationResult, with_ideal_sensor


class InProcessError(RuntimeError):
    """The in-process loop did not get where it was asked to in time."""


def plant_overrides(plant: PlantParameters) -> list:
    """``Parameter`` overrides giving the plant node the physical parameters ``plant``."""
    out = []
    for key, value in plant.to_dict().items():
        if key == 'imu':
            out += [
                Parameter(f'imu.{k}', value=to_ros_value(tuple(v) if isinstance(v, list) else v))
                for k, v in value.items()
            ]
        else:
            out.append(
                Parameter(
                    key, value=to_ros_value(tuple(value) if isinstance(value, list) else value)
                )
            )
    return out


def _changes(values: np.ndarray):
    """Return the indices where a sampled signal changes (index 0 if it starts non-zero)."""
    v = np.asarray(values, dtype=float).reshape(len(values), -1)
    idx = [0] if np.any(v[0] != 0.0) else []
    idx += list(np.nonzero(np.any(v[1:] != v[:-1], axis=1))[0] + 1)
    return [(int(k), v[k]) for k in idx]


class InProcessLoop:
    """
    Plant and controller nodes (and a driver node) in one process and one executor.

    Parameters
    ----------
    scheme : str or Scheme
        Scheme name, or a Scheme object whose name and parameters the controller gets.
    plant : PlantParameters, optional
        Nominal by default; plant node and controller design use it.
    seed : int
        IMU noise seed.
    n_samples : int
        Samples to run (the plant stops after them).
    lockstep : bool
        Lockstep (deterministic) or real-time loop.
    ideal_sensor : bool
        No IMU noise and quantisation.
    initial_tilt : float
        rad.
    controller_parameters, plant_parameters : mapping, optional
        Extra ROS parameter overrides (name → value).
    executor_class : type
        rclpy executor class: the EventsExecutor (default; its wait costs no rebuilt wait set,
        so the lockstep loop runs several times faster) or the SingleThreadedExecutor.

    """

    def __init__(
        self,
        scheme='pd_plus',
        plant: Optional[PlantParameters] = None,
        seed=0,
        n_samples=6000,
        lockstep=True,
        ideal_sensor=False,
        initial_tilt=0.0,
        controller_parameters: Mapping | None = None,
        plant_parameters: Mapping | None = None,
        executor_class=EventsExecutor,
    ):
        plant = plant or PlantParameters()
        if ideal_sensor:
            plant = with_ideal_sensor(plant)
        self.plant_params = plant
        self.lockstep = lockstep
        self.n_samples = int(n_samples)
        self.context = Context()
        rclpy.init(context=self.context)
        try:
            c_over = [Parameter('use_sim_time', value=bool(lockstep))]
            if isinstance(scheme, Scheme):
                c_over.append(Parameter('scheme', value=scheme.name))
                c_over += [
                    Parameter(
                        f'{scheme.name}.{k}',
                        value=to_ros_value(tuple(v) if isinstance(v, list) else v),
                    )
                    for k, v in scheme.params.to_dict().items()
                ]
            else:
                c_over.append(Parameter('scheme', value=str(scheme)))
            c_over += [Parameter(k, value=v) for k, v in (controller_parameters or {}).items()]
            p_over = plant_overrides(plant) + [
                Parameter('seed', value=int(seed)),
                Parameter('lockstep', value=bool(lockstep)),
                Parameter('wait_for_controller', value=True),  # real time: start with the loop
                Parameter('max_samples', value=self.n_samples),
                Parameter('initial_tilt', value=float(initial_tilt)),
            ]
            p_over += [Parameter(k, value=v) for k, v in (plant_parameters or {}).items()]
            # the plant's and driver's parameter services are not needed here; fewer entities
            # make every executor wait cheaper (rclpy rebuilds its wait set each time)
            self.plant = PlantNode(
                context=self.context, parameter_overrides=p_over, start_parameter_services=False
            )
            self.plant.loop.recorder = Recorder(self.n_samples)
            self.plant.loop.hold_at = 0  # do not start before the scenario is delivered
            self.controller = ControllerNode(
                plant=plant, context=self.context, parameter_overrides=c_over
            )
            self.driver = rclpy.create_node(
                'flexbalance_driver', context=self.context, start_parameter_services=False
            )
            self.reference_pub = self.driver.create_publisher(
                JointState, 'reference', qos.SCHEDULE
            )
            self.disturbance_pub = self.driver.create_publisher(
                WrenchStamped, 'disturbance', qos.SCHEDULE
            )
            self.executor = executor_class(context=self.context)
            for node in (self.plant, self.controller, self.driver):
                self.executor.add_node(node)
            self._clients = {}
            self.scenario = None
            self.start_wall = None
        except BaseException:
            self.close()
            raise

    # ---- spinning --------------------------------------------------------------------------
    def spin_until(self, condition, timeout=30.0, what='condition'):
        """Spin the executor until ``condition()`` is true; InProcessError after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                raise InProcessError(
                    f'in-process loop: timed out after {timeout} s waiting for {what}'
                )
            self.executor.spin_once(timeout_sec=0.005)

    def _wait_matched(self, pub, timeout=10.0):
        self.spin_until(
            lambda: pub.get_subscription_count() > 0, timeout, f'a subscriber of {pub.topic_name}'
        )

    def schedule(self, scenario: Scenario, t0_ns: int = 0):
        """
        Send the scenario's reference and disturbance changes.

        Stamped with the sample time each takes effect at (``t0_ns + k·T_s``), and wait until the
        nodes hold them.
        """
        if len(scenario.reference) < self.n_samples:
            raise ValueError(
                f'scenario: {len(scenario.reference)} samples < n_samples {self.n_samples}'
            )
        dt_ns = self.plant.dt_ns
        ref = _changes(scenario.reference[: self.n_samples])
        dist = _changes(scenario.disturbance[: self.n_samples])
        if len(ref) > 500 or len(dist) > 500:
            raise ValueError(
                'scenario: more than 500 changes; the in-process helper sends all at once'
            )
        self._wait_matched(self.reference_pub)
        self._wait_matched(self.disturbance_pub)
        before_r, before_d = len(self.controller.runtime.reference), len(self.plant.disturbance)
        for k, v in ref:
            msg = JointState()
            msg.header.stamp = ns_to_stamp(t0_ns + k * dt_ns) if (k or t0_ns) else ns_to_stamp(0)
            msg.name, msg.position, msg.velocity = ['balance'], [float(v[0])], [float(v[1])]
            self.reference_pub.publish(msg)
        for k, v in dist:
            msg = WrenchStamped()
            msg.header.stamp = ns_to_stamp(t0_ns + k * dt_ns) if (k or t0_ns) else ns_to_stamp(0)
            set_torque(msg, self.plant.plane, float(v[0]))
            self.disturbance_pub.publish(msg)
        # stamp-0 changes may already have been applied by a running loop; lockstep waits for all
        if self.lockstep:
            self.spin_until(
                lambda: (
                    len(self.controller.runtime.reference) - before_r >= len(ref)
                    and len(self.plant.disturbance) - before_d >= len(dist)
                ),
                10.0,
                'the scenario to reach the nodes',
            )
        self.scenario = scenario

    def run_until(self, sample: Optional[int] = None, timeout=120.0):
        """Run until sample ``sample − 1`` is answered (lockstep; then hold), or to the end."""
        if self.start_wall is None:
            self.start_wall = time.perf_counter()
        if not self.lockstep:
            self.spin_until(
                lambda: self.plant.finished.done(), timeout, 'the real-time run to end'
            )
            return
        target = self.n_samples if sample is None else min(int(sample), self.n_samples)
        self.plant.loop.hold_at = None if sample is None else target
        if self.plant.loop.k >= 0:
            self.plant.loop.release()
        self.spin_until(
            lambda: (
                self.plant.finished.done()
                or (self.plant.loop.k == target - 1 and self.plant.monitor.answered)
            ),
            timeout,
            f'sample {target}',
        )

    # ---- parameters ---------------------------------------------------------------------------
    def set_parameters(self, params: Iterable[Parameter], node='controller', timeout=10.0):
        """
        Call ``/<node>/set_parameters`` (rcl_interfaces/srv/SetParameters).

        As ``ros2 param set`` does; returns the list of SetParametersResult.
        """
        client = self._clients.get(node)
        if client is None:
            client = self.driver.create_client(SetParameters, f'/{node}/set_parameters')
            self._clients[node] = client
        self.spin_until(client.service_is_ready, timeout, f'service /{node}/set_parameters')
        request = SetParameters.Request(parameters=[p.to_parameter_msg() for p in params])
        future = client.call_async(request)
        self.spin_until(future.done, timeout, 'the set_parameters response')
        return list(future.result().results)

    # ---- results -------------------------------------------------------------------------------
    def result(self) -> SimulationResult:
        rec = self.plant.loop.recorder
        n = rec.n
        ref = self.scenario.reference[:n] if self.scenario is not None else np.zeros((n, 2))
        wall = time.perf_counter() - self.start_wall if self.start_wall else 0.0
        return SimulationResult(
            t=(rec.t_ns[:n] - rec.t_ns[0]) * 1e-9,
            x=rec.x[:n].copy(),
            y_ideal=rec.y_ideal[:n].copy(),
            y=rec.y[:n].copy(),
            u=rec.u[:n].copy(),
            reference=np.array(ref),
            disturbance=rec.d[:n].copy(),
            scheme_names=[(0.0, self.controller.scheme.name)],
            wall_time=wall,
            dt=self.plant.dt,
        )

    def close(self):
        for attr in ('executor',):
            ex = getattr(self, attr, None)
            if ex is not None:
                ex.shutdown(timeout_sec=1.0)
        for attr in ('driver', 'controller', 'plant'):
            node = getattr(self, attr, None)
            if node is not None:
                node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def run_closed_loop_inprocess(
    scheme, scenario: Scenario, seed=0, lockstep=True, **kwargs
) -> SimulationResult:
    """
    Run ``scheme`` through ``scenario`` on the plant and controller nodes over DDS.

    Parameters
    ----------
    scheme : str or Scheme
        Scheme name, or a scheme object to run.
    scenario : Scenario
        Reference and disturbance signals.
    seed : int
        IMU noise seed (the offline simulator's ``seed``).
    lockstep : bool
        Deterministic lockstep (default) or real time.
    **kwargs
        More :class:`InProcessLoop` arguments (plant, ideal_sensor, initial_tilt, ...).

    Returns
    -------
    SimulationResult
        Recorded by the plant node: state, ideal and measured IMU signals, the command applied
        over each sample and the disturbance, one row per sample.

    """
    with InProcessLoop(
        scheme, seed=seed, n_samples=scenario.n_samples, lockstep=lockstep, **kwargs
    ) as loop:
        if lockstep:
            loop.schedule(scenario)
            loop.run_until(None)
        else:
            loop.plant.loop.hold_at = None
            loop.spin_until(lambda: loop.plant.loop.k >= 0, 10.0, 'the first sample')
            loop.schedule(scenario, t0_ns=int(loop.plant.loop.recorder.t_ns[0]))
            loop.run_until(None, timeout=10.0 + 3.0 * scenario.n_samples * scenario.dt)
        return loop.result()
