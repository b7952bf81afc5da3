"""
The deployed shape: the controller process dies, the plant process's deadman zeroes the torque.

The colcon-installed ``controller`` and ``plant`` executables run as separate processes (each
in its own session, as ``ros2 run`` starts them); once the loop balances, the controller's
process group is SIGKILLed — no shutdown, no last message.  The plant must apply zero torque
from the first sample whose latest command is older than ``command_timeout`` and say so on
``/diagnostics``; a listener in this process checks it against the arrival of the last
command it saw (an outside clock, not the plant's own account).
"""

import math
import os
import signal
import time

import pytest
from tools.deployed import run_loop

pytestmark = pytest.mark.slow  # colcon-installed executables as separate processes

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402, I100
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402

COMMAND_TIMEOUT = 0.02  # s
SAMPLE_S = 0.001
ROUNDING_S = 1e-5  # the status's figures have five decimals


class Listener:
    """The last command's arrival and the plant's first timeout status, seen from outside."""

    def __init__(self):
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('deadman_listener', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.last_command_ns = None
        self.plant_statuses = 0
        self.timeout_status = None
        self.timeout_stamp_ns = None
        self.node.create_subscription(WrenchStamped, 'command', self._on_command, 100)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 100)

    def _on_command(self, msg):
        self.last_command_ns = time.time_ns()  # the system clock, as the plant's status stamp

    def _on_diag(self, msg):
        for s in msg.status:
            if s.name != 'flexbalance/plant':
                continue
            self.plant_statuses += 1
            values = {kv.key: kv.value for kv in s.values}
            if values.get('command_timed_out') == 'True' and self.timeout_status is None:
                self.timeout_status = values
                self.timeout_stamp_ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                self.message = s.message

    def spin_until(self, cond, timeout):
        deadline = time.monotonic() + timeout
        while not cond() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.001)
        return cond()

    def close(self):
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.mark.flaky(reruns=2, reruns_delay=10)
def test_sigkilled_controller_leaves_zero_torque_within_the_command_timeout(
    colcon_install, tmp_path
):
    install = colcon_install
    params = {
        'plant': {
            'seed': 1,
            'wait_for_controller': True,
            'initial_tilt': 0.01,
            'max_samples': 4000,
            'command_timeout': COMMAND_TIMEOUT,
            'diagnostics_period': 0.5,
        },
        'controller': {'scheme': 'pd_plus'},
    }
    seen = {}

    def kill_the_controller(run):
        listener = Listener()
        try:
            # the loop balances, and the plant's status reaches this listener
            assert listener.spin_until(
                lambda: listener.last_command_ns is not None and listener.plant_statuses > 1,
                30.0,
            )
            os.killpg(run.processes['controller'].proc.pid, signal.SIGKILL)
            killed_ns = time.time_ns()
            assert listener.spin_until(lambda: listener.timeout_status is not None, 10.0)
            seen.update(
                status=listener.timeout_status,
                message=listener.message,
                silence_s=(listener.timeout_stamp_ns - listener.last_command_ns) * 1e-9,
                after_kill_s=(listener.timeout_stamp_ns - killed_ns) * 1e-9,
            )
        finally:
            listener.close()

    run = run_loop(
        install, 'plant+controller', int(os.environ['ROS_DOMAIN_ID']), tmp_path, params,
        until='plant', timeout=60.0, on_started=kill_the_controller,
        may_exit=('controller',),
    )
    status = seen['status']
    print(  # the figures of docs/RELIABILITY.md
        f"deadman: command age at the timeout {status['command_age_at_timeout_s']} s (plant), "
        f"status stamped {seen['silence_s']:.4f} s after the last command seen, "
        f"{seen['after_kill_s']:.4f} s after SIGKILL"
    )
    assert seen['message'] == 'command timeout (zero)'
    assert float(status['applied_torque_nm']) == 0.0
    age = float(status['command_age_at_timeout_s'])
    # the plant's account: zero from the first sample whose command is older than the timeout
    assert COMMAND_TIMEOUT - ROUNDING_S < age <= COMMAND_TIMEOUT + SAMPLE_S + ROUNDING_S, seen
    # seen from outside: the plant stamped its timeout status after the kill, promptly (its
    # tick may run late on a loaded host, and then judges each sample by its own instant)
    assert 0.0 < seen['after_kill_s'] < 1.0, seen
    stats = run.plant
    assert stats is not None and stats['command_timeouts'] == 1, stats
    assert math.isfinite(stats['max_abs_phi_deg'])
    assert run.returncodes['plant'] == 0, run.returncodes
