"""The offline closed-loop simulator and the scenario signals (no ROS)."""

from .imu_mismatch import ImuMismatch, simulate_mismatched
from .scenarios import impulse_scenario, Scenario, SCENARIOS, step_scenario
from .simulator import simulate, SimulationResult, text_progress, with_ideal_sensor

__all__ = [
    'ImuMismatch',
    'SCENARIOS',
    'Scenario',
    'SimulationResult',
    'impulse_scenario',
    'simulate',
    'simulate_mismatched',
    'step_scenario',
    'text_progress',
    'with_ideal_sensor',
]
