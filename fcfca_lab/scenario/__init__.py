"""Scenarios: files, the in-process run, metrics, the FCFCA-vs-baseline comparison and sweeps."""

from .loader import Event, Fault, PaperFigures, Scenario, VehicleSpec, load_scenario, parse_scenario
from .metrics import Breach, ChainCollision, Metrics, compute
from .runner import RunResult, guidance_config, run

__all__ = ["Breach", "ChainCollision", "Event", "Fault", "Metrics", "PaperFigures", "RunResult",
           "Scenario", "VehicleSpec", "compute", "guidance_config", "load_scenario", "parse_scenario", "run"]
