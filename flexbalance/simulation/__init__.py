"""The offline closed-loop simulator and the scenario signals (no ROS)."""

from .scenarios import impulse_scenario, Scenario, SCENARIOS, step_scenario
from .simulator import simulate, SimulationResult, text_progress, with_ideal_sensor

__all__ = [
    'SCENARIOS',
    'Scenario',
    'SimulationResult',
    'impulse_scenario',
    'simulate',
    'step_scenario',
    'text_progress',
    'with_ideal_sensor',
]
