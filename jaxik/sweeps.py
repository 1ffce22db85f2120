"""Sweep files and runs of them into an output folder (``jaxik.run_sweep``)."""

from jaxik.outputs._scenario import paper_scenario
from jaxik.runs._orchestrate import RunError, SweepResult, run_sweep
from jaxik.runs._outputs import FOLDER_FILES, Output, Products
from jaxik.runs._sweep import PathLengthWarning, Sweep, SweepError, load_sweep, parse_sweep, setting_keys

__all__ = ["FOLDER_FILES", "Output", "PathLengthWarning", "Products", "RunError", "Sweep", "SweepError", "SweepResult", "load_sweep",
           "paper_scenario", "parse_sweep", "run_sweep", "setting_keys"]
