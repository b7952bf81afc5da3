"""
Shared test helper.

A private rclpy context with one EventsExecutor (the executor the nodes run on by default, several
times cheaper per callback than the SingleThreadedExecutor), a driver node and the nodes under
test, spun in bounded loops of ``spin_once`` with a timeout (the pattern of rclpy's own tests;
this EventsExecutor runs no callback in a ``spin`` without one).
"""

import time

import rclpy
from rclpy.context import Context
from rclpy.experimental import EventsExecutor


class Harness:
    """A private context with an executor, a test node and any nodes under test."""

    def __init__(self, driver_name='test_driver'):
        self.context = Context()
        rclpy.init(context=self.context)
        self.executor = EventsExecutor(context=self.context)
        self.node = rclpy.create_node(
            driver_name, context=self.context, start_parameter_services=False
        )
        self.executor.add_node(self.node)
        self.nodes = [self.node]

    def add(self, node):
        self.executor.add_node(node)
        self.nodes.append(node)
        return node

    def spin_until(self, cond, timeout=10.0):
        deadline = time.monotonic() + timeout
        while not cond():
            assert time.monotonic() < deadline, 'timed out'
            self.executor.spin_once(timeout_sec=0.002)

    def spin_for(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.002)

    def close(self):
        self.executor.shutdown(timeout_sec=1.0)
        for n in reversed(self.nodes):
            n.destroy_node()
        rclpy.try_shutdown(context=self.context)
