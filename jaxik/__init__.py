"""jaxik: a JAX batch analyzer of the seed's q7 generator for a PUMA-type arm on an underwater vehicle.

The specification is ``shared/MODEL.md`` (a reading of the 2018 seed paper).
"""

from ._batch import BatchPlan, batch_metrics, iter_batch, run_batch, sample_paths, stack_settings, use_host_devices
from ._families import Orientation, Paper, SeedLike, Spline, Workspace, sample_family
from ._generator import STOP_REASONS, GeneratorOutput, GeneratorState, Pose
from ._gradient import GradientParams, simulate_gradient
from ._oracle import BLOCKING, OracleParams, OracleResult, oracle
from ._generator import init as generator_init
from ._generator import update as generator_update
from ._indicators import NAMES as INDICATOR_NAMES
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
from ._simulate import Run, simulate
from ._stats import mean_interval, summarize, wilson
from ._sweep import Sweep, SweepError, load_sweep, parse_sweep
from ._trajectory import Trajectory

__all__ = [
    "BatchPlan", "Orientation", "Paper", "SeedLike", "Spline", "Sweep", "SweepError",
    "batch_metrics", "iter_batch", "load_sweep", "mean_interval", "parse_sweep", "run_batch",
    "sample_family", "sample_paths", "stack_settings", "summarize", "use_host_devices", "wilson",
    "ArmParams", "DriveParams", "Excursion", "GeneratorOutput", "GeneratorParams",
    "GeneratorState", "INDICATOR_NAMES", "MetricParams", "Metrics", "Path", "PlanarPath",
    "Pose", "Run", "STOP_REASONS", "Settings", "SplinePath", "Trajectory",
    "combine_indicators", "constant_orientation", "evaluate", "fk", "generator_init",
    "generator_update", "ik", "indicators", "joint_points", "planar_path", "sample",
    "simulate", "spline_path", "wrap",
    "PAPER_EVENTS", "PaperPoint", "paper_path", "paper_path_spec",
    "BLOCKING", "GradientParams", "OracleParams", "OracleResult", "Workspace", "oracle", "simulate_gradient",
]
