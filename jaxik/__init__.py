"""jaxik: a JAX batch analyzer of the seed's q7 generator for a PUMA-type arm on an underwater vehicle.

The specification is ``docs/method.md`` (a reading of the 2018 seed paper).

The stable surface is :data:`__all__`, grouped by use: a few verbs and the parameter
classes at the top level, and namespaces for the rest (``jaxik.paths``,
``jaxik.methods``, ``jaxik.stats``, ``jaxik.table``, ``jaxik.sweeps``, ``jaxik.schema``;
``jaxik.testing`` holds the NumPy cross-check implementation used by the tests). Other
names importable from ``jaxik`` are kept for older callers and may move.
"""

# The methods first: importing them registers the shipped ones (jaxik.methods.__init__).
from jaxik import methods  # isort: skip
from jaxik import outputs, paths, stats, sweeps, table
from jaxik.batch._batch import BatchPlan, batch_metrics, iter_batch, run_batch, stack_settings
from jaxik.core._program import STOP_REASONS, GeneratorOutput, Pose
from jaxik.engine._devices import use_host_devices
from jaxik.methods._relay import GeneratorState
from jaxik.paths._draw import row_steps, sample_family, sample_paths
from jaxik.paths._families import File, Orientation, Paper, SeedLike, Spline, Workspace
from jaxik.paths._pathfile import PathFileError, read_path, write_path
from jaxik.methods._gradient import GradientParams, simulate_gradient
from jaxik.methods._oracle import BLOCKING, OracleParams, OracleResult, oracle
from jaxik.methods._relay import init as generator_init
from jaxik.methods._relay import update as generator_update
from jaxik.core._indicators import combine as combine_indicators
from jaxik.core._indicators import indicators
from jaxik.core._kinematics import fk, ik, joint_points, wrap
from jaxik.engine._metrics import Metrics
from jaxik.paths._paper import PAPER_EVENTS, PaperPoint, paper_path, paper_path_spec
from jaxik.core._params import ArmParams, DriveParams, GeneratorParams, MetricParams, Settings
from jaxik.paths._geometry import (
    Excursion,
    Path,
    PlanarPath,
    SplinePath,
    constant_orientation,
    evaluate,
    planar_path,
    sample,
    spline_path,
)
from jaxik.runs._orchestrate import RunError, SweepResult, run_sweep
from jaxik.core._schema import INDICATOR_NAMES
from jaxik.engine._simulate import Run, simulate
from jaxik.stats._stats import mean_interval, summarize, wilson
from jaxik.runs._sweep import Sweep, SweepError, load_sweep, parse_sweep
from jaxik.core._trajectory import Trajectory

__all__ = [
    # verbs
    "fk", "ik", "simulate", "oracle", "run_batch", "iter_batch", "batch_metrics", "run_sweep", "load_sweep", "parse_sweep",
    "sample", "sample_paths", "paper_path", "read_path", "write_path",
    # parameters and results
    "Settings", "ArmParams", "GeneratorParams", "DriveParams", "MetricParams",
    "Trajectory", "Run", "Metrics", "Sweep", "SweepResult", "SweepError", "RunError",
    "INDICATOR_NAMES", "STOP_REASONS", "OracleResult", "PathFileError",
    # namespaces
    "paths", "methods", "stats", "table", "sweeps", "schema",
]


def __getattr__(name):
    # ``jaxik.schema`` is imported on first use, so that ``python -m jaxik.schema`` (which
    # writes docs/settings.md) runs it as a fresh module.
    if name == "schema":
        import importlib

        return importlib.import_module("jaxik.schema")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
