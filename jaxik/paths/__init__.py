"""Program paths: geometry, sampling, the randomized families and the seed's scenario."""

from jaxik.paths._draw import last_step, row_steps, sample_family, sample_paths
from jaxik.paths._families import FAMILIES, Orientation, Paper, SeedLike, Spline, family_from_name, path_keys
from jaxik.paths._paper import PAPER_EVENTS, PaperPoint, paper_path, paper_path_spec
from jaxik.paths._geometry import Excursion, Path, PlanarPath, SplinePath, constant_orientation, evaluate, planar_path, sample, spline_path
from jaxik.core._trajectory import Trajectory

__all__ = ["FAMILIES", "Excursion", "Orientation", "PAPER_EVENTS", "Paper", "PaperPoint", "Path", "PlanarPath",
           "SeedLike", "Spline", "SplinePath", "Trajectory", "constant_orientation", "evaluate", "family_from_name",
           "paper_path", "paper_path_spec", "path_keys", "planar_path", "sample", "sample_family", "sample_paths",
           "spline_path", "last_step", "row_steps"]
