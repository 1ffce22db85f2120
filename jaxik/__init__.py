"""jaxik: a JAX batch analyzer of the seed's q7 generator for a PUMA-type arm on an underwater vehicle.

The specification is ``docs/method.md`` (a reading of the 2018 seed paper).

The stable surface is :data:`__all__`, grouped by use: a few verbs and the parameter
classes at the top level, and namespaces for the rest (``jaxik.paths``,
``jaxik.methods``, ``jaxik.stats``, ``jaxik.table``, ``jaxik.sweeps``, ``jaxik.schema``;
``jaxik.testing`` holds the NumPy cross-check implementation used by the tests). Other
names importable from ``jaxik`` are kept for older callers and may move.
"""

from . import methods, paths, stats, sweeps, table
from ._batch import BatchPlan, batch_metrics, iter_batch, run_batch, sample_paths, stack_settings, use_host_devices
from ._families import Orientation, Paper, SeedLike, Spline, Workspace
from ._batch import row_steps, sample_family
from ._generator import STOP_REASONS, GeneratorOutput, GeneratorState, Pose
from ._gradient import GradientParams, simulate_gradient
from ._oracle import BLOCKING, OracleParams, OracleResult, oracle
from ._generator import init as generator_init
from ._generator import update as generator_update
from ._indicators import combine as combine_indicators
from ._indicators import indicators
from ._kinematics import fk, ik, joint_points, wrap
from ._metrics import Metrics
from ._paper import PAPER_EVENTS, PaperPoint, paper_path, paper_path_spec
from ._params import ArmParams, DriveParams, GeneratorParams, MetricParams, Settings
from ._paths import (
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
from ._runner import RunError, SweepResult, run_sweep
from ._schema import INDICATOR_NAMES
from ._simulate import Run, simulate
from ._stats import mean_interval, summarize, wilson
from ._sweep import Sweep, SweepError, load_sweep, parse_sweep
from ._trajectory import Trajectory

__all__ = [
    # verbs
    "fk", "ik", "simulate", "oracle", "run_batch", "iter_batch", "batch_metrics", "run_sweep", "load_sweep", "parse_sweep",
    "sample", "sample_paths", "paper_path",
    # parameters and results
    "Settings", "ArmParams", "GeneratorParams", "DriveParams", "MetricParams",
    "Trajectory", "Run", "Metrics", "Sweep", "SweepResult", "SweepError", "RunError",
    "INDICATOR_NAMES", "STOP_REASONS", "OracleResult",
    # namespaces
    "paths", "methods", "stats", "table", "sweeps", "schema",
]


def __getattr__(name):
    # ``jaxik.schema`` is imported on first use, so that ``python -m jaxik.schema`` (which
    # writes docs/settings.md) runs it as a fresh module.
    if name == "schema":
        import importlib

        return importlib.import_module(".schema", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
