"""``controller`` node: runs one balance scheme of :mod:`flexbalance.schemes` on IMU messages.

Per valid IMU sample (stamp ``t``)::

    (φ_m, φ̇_m, a_m) = imu_frames.decode(msg, mounting)
    r               = reference in force at t          (sensor_msgs/JointState, scheduled by stamp)
    u               = scheme.step((φ_m, φ̇_m, a_m), r)
    publish WrenchStamped(stamp = t, torque about the plane's axis = u) on `command`

Parameter changes (``ros2 param set /controller scheme kalman_lqr``, gains ``<scheme>.<field>``)
are validated — the candidate design is built — in the set-parameters callback; the candidate
is swapped in at the next IMU sample, reset bumplessly from that measurement and the last
command.  A rejected change leaves the running scheme untouched and says why.

Safety: samples with non-finite fields, a degenerate quaternion or a stamp older than the last
one are rejected and counted; with no valid sample for ``timeout`` seconds the node commands
zero torque (or holds the last command, ``timeout_action``) and resets the scheme from the
first sample when data returns.  Diagnostics go to ``/diagnostics`` at ~2 Hz.
"""

from __future__ import annotations

import math
import threading
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import ParameterType, SetParametersResult
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from sensor_msgs.msg import Imu, JointState

from ..imu_frames import ImuFrameError, decode
from ..model.parameters import (ParameterError, PlantParameters, default_config_dir,
                                load_ros_parameters, nominal_parameters)
from ..schemes.base import SchemeParameterError
from ..schemes.registry import scheme_class, scheme_names
from .ros_params import (Schedule, declare_mounting_parameters, declare_scheme_parameters,
                         descriptor, imu_message_vectors, mounting_from_node,
                         scheme_parameters_from_values, scheme_values_from_node, set_torque,
                         stamp_to_ns)

SENSOR_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                        history=HistoryPolicy.KEEP_LAST)
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
SCHEDULE_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                          history=HistoryPolicy.KEEP_LAST)
TIMEOUT_ACTIONS = ("zero", "hold")


def load_plant(path: str, plane: str):
    """Plant parameters the schemes are designed for, and a note on where they came from.

    Frontal: section ``plant`` of ``path`` (default ``config/plant.yaml``).  Sagittal: section
    ``plant_sagittal`` if the file has one, else the nominal (frontal) constants — the source
    gives no sagittal data.
    """
    path = path or str(default_config_dir() / "plant.yaml")
    section = "plant" if plane == "frontal" else "plant_sagittal"
    try:
        return PlantParameters.from_dict(load_ros_parameters(path, section)), f"{path} [{section}]"
    except ParameterError:
        if plane == "frontal":
            raise
        return nominal_parameters(), f"nominal constants (no '{section}' section in {path})"


class ControllerNode(Node):
    """Balance controller: IMU in, torque command out.

    Parameters
    ----------
    plant : PlantParameters, optional
        Design plant given directly (in-process use); by default it is read from
        ``plant_config``.
    **kwargs
        Go to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``...).
    """

    def __init__(self, plant: PlantParameters | None = None, **kwargs):
        super().__init__("controller", **kwargs)
        D, S, B = ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_STRING, ParameterType.PARAMETER_BOOL
        self.declare_parameter("scheme", "pd_plus", descriptor(
            f"active balance scheme; one of {', '.join(scheme_names())}", type_=S))
        self.declare_parameter("plant_config", "", descriptor(
            "plant parameter file the schemes are designed for; empty = installed config/plant.yaml",
            read_only=True, type_=S))
        declare_mounting_parameters(self)
        plane = self.get_parameter("plane").value
        if plant is None:
            self.plant, plant_source = load_plant(self.get_parameter("plant_config").value, plane)
        else:
            self.plant, plant_source = plant, "the caller"
        self.declare_parameter("gravity", self.plant.gravity, descriptor(
            "g used to remove gravity from the specific force", "m/s²", 0.0, 100.0, read_only=True,
            type_=D))
        self.declare_parameter("imu.length", self.plant.length, descriptor(
            "distance joint → IMU (centripetal term; only used when encoding)", "m", 0.0, 10.0,
            read_only=True, type_=D))
        self.declare_parameter("timeout", 0.1, descriptor(
            "no valid IMU sample for this long → timeout_action", "s", 0.001, 60.0, type_=D))
        self.declare_parameter("timeout_action", "zero", descriptor(
            "on IMU timeout: 'zero' torque or 'hold' the last command", type_=S))
        self.declare_parameter("frame_id", "base_link", descriptor(
            "header.frame_id of the command", read_only=True, type_=S))
        self.declare_parameter("diagnostics_period", 0.5, descriptor(
            "period of /diagnostics messages", "s", 0.05, 60.0, read_only=True, type_=D))
        declare_scheme_parameters(self)

        self.mounting, self.plane = mounting_from_node(
            self, self.get_parameter("imu.length").value, self.get_parameter("gravity").value)
        self.timeout = float(self.get_parameter("timeout").value)
        self.timeout_action = self._check_timeout_action(self.get_parameter("timeout_action").value)
        self.frame_id = self.get_parameter("frame_id").value

        name = self.get_parameter("scheme").value
        try:
            self.scheme = self._build(name, {})
        except (SchemeParameterError, ValueError) as exc:
            raise SchemeParameterError(f"controller: cannot start: {exc}") from None

        self.reference = Schedule((0.0, 0.0))
        self._lock = threading.Lock()       # parameter service vs IMU callback (multi-threaded executors)
        self._candidate = None              # built and validated in the parameter callback
        self._pending = None                # swapped in at the next IMU sample
        self._needs_reset = True            # first sample (and after a timeout): bumpless start
        self.last_command = 0.0
        self.last_measurement = None
        self._last_stamp = None
        self._last_valid_time = None        # node clock, s
        self.timed_out = False
        self.counts = {"samples": 0, "rejected_samples": 0, "duplicates": 0, "saturated": 0,
                       "timeouts": 0, "swaps": 0, "rejected_references": 0}
        self._compute_ns = []               # since the last diagnostics message
        self._diag_samples = 0
        self._diag_time = time.monotonic()
        self.finished = Future()            # never completes: the node runs until shut down

        self.command_pub = self.create_publisher(WrenchStamped, "command", RELIABLE)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_subscription(Imu, "imu", self._on_imu, SENSOR_QOS)
        self.create_subscription(JointState, "reference", self._on_reference, SCHEDULE_QOS)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._parameters_set)
        self._watchdog = self.create_timer(min(0.01, self.timeout / 4), self._check_timeout)
        self.create_timer(self.get_parameter("diagnostics_period").value, self._publish_diagnostics)
        self.get_logger().info(
            f"controller: scheme {name}, plane {self.plane} (IMU axis {self.mounting.axis}, sign "
            f"{self.mounting.sign:+d}), plant from {plant_source}")

    # ---- schemes ------------------------------------------------------------------------------
    def _build(self, name, proposed):
        """Scheme ``name`` designed from the current ROS values overlaid with ``proposed``."""
        values = scheme_values_from_node(self, name)
        values.update({k: v for k, v in proposed.items() if k.startswith(f"{name}.")})
        cls = scheme_class(name)
        return cls(self.plant, scheme_parameters_from_values(name, values))

    @staticmethod
    def _check_timeout_action(action):
        if action not in TIMEOUT_ACTIONS:
            raise ValueError(f"timeout_action: expected one of {TIMEOUT_ACTIONS}, got {action!r}")
        return action

    def _validate_parameters(self, params):
        """Validate a set-parameters request; build (design) the candidate scheme. No swap here."""
        proposed = {p.name: p.value for p in params}
        try:
            for p in params:
                if p.name == "timeout" and not (math.isfinite(p.value) and p.value > 0):
                    raise ValueError(f"timeout: must be a positive number of seconds, got {p.value}")
                if p.name == "timeout_action":
                    self._check_timeout_action(p.value)
            current = self.get_parameter("scheme").value
            name = proposed.get("scheme", current)
            scheme_class(name)  # unknown name → the reason lists the valid ones
            touched = {k.split(".", 1)[0] for k in proposed if "." in k} & set(scheme_names())
            candidate = None
            for other in sorted(touched - {name}):
                self._build(other, proposed)  # validate (and trial-design) inactive schemes too
            if name != current or name in touched:
                candidate = self._build(name, proposed)
        except (SchemeParameterError, ParameterError, ValueError) as exc:
            self.get_logger().warn(f"rejected parameter change: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        with self._lock:
            self._candidate = candidate
        return SetParametersResult(successful=True)

    def _parameters_set(self, params):
        names = {p.name for p in params}
        with self._lock:
            if self._candidate is not None:
                self._pending, self._candidate = self._candidate, None
        if "timeout" in names:
            self.timeout = float(self.get_parameter("timeout").value)
        if "timeout_action" in names:
            self.timeout_action = self.get_parameter("timeout_action").value

    # ---- the loop -------------------------------------------------------------------------------
    def _reject(self, why):
        self.counts["rejected_samples"] += 1
        if self.counts["rejected_samples"] <= 10 or self.counts["rejected_samples"] % 1000 == 0:
            self.get_logger().warn(f"rejected IMU sample ({self.counts['rejected_samples']} so far): {why}")

    def _on_imu(self, msg):
        start = time.perf_counter_ns()
        stamp = stamp_to_ns(msg.header.stamp)
        if self._last_stamp is not None:
            if stamp == self._last_stamp:
                # a repeated sample (lockstep resend): answer it again, do not step the scheme
                self.counts["duplicates"] += 1
                self._publish(self.last_command, msg.header.stamp)
                return
            if stamp < self._last_stamp:
                self._reject(f"stamp {stamp} ns older than the last one {self._last_stamp} ns")
                return
        try:
            y = decode(*imu_message_vectors(msg), self.mounting)
        except ImuFrameError as exc:
            self._reject(str(exc))
            return
        self._last_stamp = stamp
        self._last_valid_time = self.get_clock().now().nanoseconds * 1e-9
        reference = self.reference.at(stamp)
        with self._lock:
            pending, self._pending = self._pending, None
        if pending is not None:
            old = self.scheme.name
            pending.reset(y, self.last_command, reference)
            self.scheme = pending
            self.counts["swaps"] += 1
            self._needs_reset = False
            self.get_logger().info(f"switched scheme {old} → {pending.name} at t = {stamp * 1e-9:.3f} s")
        if self.timed_out:
            self.timed_out = False
            self.get_logger().info("IMU data back: resuming (scheme reset from the new sample)")
        if self._needs_reset:
            self.scheme.reset(y, self.last_command, reference)
            self._needs_reset = False
        u = self.scheme.step(y, reference)
        if not math.isfinite(u):  # never send a wild torque; restart the scheme next sample
            self.get_logger().error(f"{self.scheme.name} produced a non-finite torque; holding")
            u = self.last_command
            self._needs_reset = True
        self.last_command = u
        self.last_measurement = y
        self.counts["samples"] += 1
        self._diag_samples += 1
        if abs(u) >= self.plant.torque_max * (1 - 1e-9):
            self.counts["saturated"] += 1
        self._publish(u, msg.header.stamp)
        self._compute_ns.append(time.perf_counter_ns() - start)

    def _publish(self, u, stamp):
        cmd = WrenchStamped()
        cmd.header.stamp = stamp
        cmd.header.frame_id = self.frame_id
        set_torque(cmd, self.plane, u)
        self.command_pub.publish(cmd)

    def _on_reference(self, msg):
        try:
            phi = float(msg.position[0])
            dphi = float(msg.velocity[0]) if len(msg.velocity) else 0.0
        except IndexError:
            self.counts["rejected_references"] += 1
            self.get_logger().warn("reference: JointState without position[0]; ignored")
            return
        if not (math.isfinite(phi) and math.isfinite(dphi)):
            self.counts["rejected_references"] += 1
            self.get_logger().warn("reference: non-finite value ignored")
            return
        self.reference.add(stamp_to_ns(msg.header.stamp), (phi, dphi))

    # ---- watchdog and diagnostics ------------------------------------------------------------
    def _check_timeout(self):
        if self._last_valid_time is None:
            return  # never had data: nothing to protect yet
        now = self.get_clock().now()
        age = now.nanoseconds * 1e-9 - self._last_valid_time
        if age < self.timeout:
            return
        if not self.timed_out:
            self.timed_out = True
            self.counts["timeouts"] += 1
            self._needs_reset = True
            self.get_logger().warn(
                f"IMU timeout: no valid sample for {age:.3f} s; commanding "
                f"{'zero torque' if self.timeout_action == 'zero' else 'the last command'}")
            self._publish_diagnostics()
        if self.timeout_action == "zero":
            self.last_command = 0.0
        self._publish(self.last_command, now.to_msg())

    def diagnostics(self) -> DiagnosticStatus:
        now = time.monotonic()
        rate = self._diag_samples / max(now - self._diag_time, 1e-9)
        self._diag_samples, self._diag_time = 0, now
        comp = sorted(self._compute_ns)
        self._compute_ns = []
        age = (self.get_clock().now().nanoseconds * 1e-9 - self._last_valid_time
               if self._last_valid_time is not None else math.inf)
        status = DiagnosticStatus(name="flexbalance/controller", hardware_id=self.frame_id)
        if self._last_valid_time is None:
            status.level, status.message = DiagnosticStatus.WARN, "waiting for IMU data"
        elif self.timed_out:
            status.level, status.message = DiagnosticStatus.ERROR, f"IMU timeout ({self.timeout_action})"
        else:
            status.level, status.message = DiagnosticStatus.OK, f"running {self.scheme.name}"
        values = {
            "scheme": self.scheme.name, "imu_rate_hz": f"{rate:.1f}", "imu_age_s": f"{age:.4f}",
            "compute_time_median_us": f"{comp[len(comp) // 2] / 1e3:.1f}" if comp else "nan",
            "compute_time_max_us": f"{comp[-1] / 1e3:.1f}" if comp else "nan",
            "last_command_nm": f"{self.last_command:.4f}", "timed_out": str(self.timed_out),
        }
        values.update({k: str(v) for k, v in self.counts.items()})
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        return status

    def _publish_diagnostics(self):
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [self.diagnostics()]
        self.diag_pub.publish(arr)


def main(args=None):
    rclpy.init(args=args)
    node = None
    try:
        from .plant_node import make_executor

        node = ControllerNode()
        executor = make_executor(args)
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
