"""Simulator of paired optical + forward-looking-sonar surveys with ground truth."""

from app.core.sim.config import CLASSES, SCENARIOS, SimConfig, apply_scenario
from app.core.sim.survey import simulate_survey

__all__ = ["CLASSES", "SCENARIOS", "SimConfig", "apply_scenario", "simulate_survey"]
