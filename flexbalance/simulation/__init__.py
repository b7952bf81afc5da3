"""The offline closed-loop simulator and the scenario signals (no ROS)."""

from .scenarios import SCENARIOS, Scenario, impulse_scenario, step_scenario
from .simulator import SimulationResult, simulate, text_progress, with_ideal_sensor

__all__ = ["SCENARIOS", "Scenario", "SimulationResult", "impulse_scenario", "simulate",
           "step_scenario", "text_progress", "with_ideal_sensor"]
