"""Performance measures (SPEC §4): time-domain measures, the linear closed loop,
transfer-function identification and robustness analysis.  No ROS."""

from .closed_loop import ClosedLoop, closed_loop
from .time_domain import (ImpulseMetrics, StepMetrics, impulse_metrics, overshoot, rms,
                          settling_time, step_metrics)

__all__ = ["ClosedLoop", "ImpulseMetrics", "StepMetrics", "closed_loop", "impulse_metrics",
           "overshoot", "rms", "settling_time", "step_metrics"]
