"""Sweep files and runs of them into an output folder (``jaxik.run_sweep``)."""

from ._runner import RunError, SweepResult, paper_scenario, run_sweep
from ._sweep import Sweep, SweepError, load_sweep, parse_sweep, setting_keys

__all__ = ["RunError", "Sweep", "SweepError", "SweepResult", "load_sweep", "paper_scenario", "parse_sweep",
           "run_sweep", "setting_keys"]
