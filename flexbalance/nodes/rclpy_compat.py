"""
The few places where the nodes need rclpy internals, each with the reason.

* Parameter overrides that name no declared parameter: rclpy keeps them in
  ``Node._parameter_overrides`` and has no public accessor; with
  ``allow_undeclared_parameters=False`` it silently ignores them, so a typo in a params file
  would go unnoticed (:func:`parameter_overrides`).
* Reasons of rejected parameter changes: rclpy's type-mismatch reason does not name the
  parameter, and an undeclared name gets "undeclared parameter(s): []".  :class:`NamedReasons`
  overrides ``Node._apply_descriptor`` (private) and ``set_parameters_atomically`` (public) so
  every reason names the parameter.
* The EventsExecutor is ``rclpy.experimental`` in Jazzy (and in the 7.1.6 wheels ``spin()``
  never runs a callback; the runner spins it with ``spin_once``): :func:`events_executor`.
"""

from __future__ import annotations

import difflib
from typing import Iterable

from rcl_interfaces.msg import SetParametersResult


def parameter_overrides(node) -> dict:
    """Return the node's parameter overrides (params files, ``-p``), name → Parameter."""
    return dict(getattr(node, '_parameter_overrides', {}))


def declared_names(node) -> list:
    """Return the names of every parameter the node declared, sorted."""
    return sorted(node.get_parameters_by_prefix(''))


def closest(name: str, names: Iterable[str]) -> str:
    """Return ``name`` with a "did you mean" hint naming the closest of ``names``, if any."""
    close = difflib.get_close_matches(name, sorted(names), n=1, cutoff=0.6)
    return name + (f' (did you mean {close[0]}?)' if close else '')


class NamedReasons:
    """Node mix-in: every rejected parameter change's reason names the parameter."""

    def set_parameters_atomically(self, parameter_list):
        unknown = [p.name for p in parameter_list if not self.has_parameter(p.name)]
        if unknown:
            names = declared_names(self)
            reason = f'unknown parameter(s) {", ".join(closest(n, names) for n in unknown)}'
            self.get_logger().warn(f'rejected parameter change: {reason}')
            return SetParametersResult(successful=False, reason=reason)
        return super().set_parameters_atomically(parameter_list)

    def _apply_descriptor(self, parameter, descriptor=None, check_read_only=True):
        result = super()._apply_descriptor(parameter, descriptor, check_read_only)
        if not result.successful and parameter.name not in result.reason:
            result.reason = f'{parameter.name}: {result.reason}'
        return result


def events_executor(context=None):
    """Return an ``rclpy.experimental.EventsExecutor`` (ImportError/RuntimeError if none)."""
    from rclpy.experimental import EventsExecutor

    return EventsExecutor(context=context)
