"""
Performance measures (SPEC §4).

Time-domain measures, the linear closed loop, transfer-function identification and robustness
analysis. No ROS.
"""

from .closed_loop import closed_loop, ClosedLoop
from .time_domain import (
    impulse_metrics,
    ImpulseMetrics,
    overshoot,
    rms,
    settling_time,
    step_metrics,
    StepMetrics,
)

__all__ = [
    'ClosedLoop',
    'ImpulseMetrics',
    'StepMetrics',
    'closed_loop',
    'impulse_metrics',
    'overshoot',
    'rms',
    'settling_time',
    'step_metrics',
]
