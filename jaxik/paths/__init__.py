"""Program paths: geometry, sampling, the randomized families and the seed's scenario."""

from jaxik.paths._draw import family_table, last_step, row_steps, sample_family, sample_paths
from jaxik.paths._families import FAMILIES, File, Orientation, Paper, SeedLike, Spline, family_from_name, path_keys
from jaxik.paths._pathfile import COLUMNS, PathFileError, read_path, write_path
from jaxik.paths._table import FilePath, PathTable
from jaxik.paths._paper import PAPER_EVENTS, PaperPoint, paper_path, paper_path_spec
from jaxik.paths._geometry import (Excursion, Path, PlanarPath, SplinePath, at_end, constant_orientation, end_time,
                                   evaluate, planar_path, pose_at, sample, spline_path)
from jaxik.core._trajectory import Trajectory

__all__ = ["COLUMNS", "FAMILIES", "Excursion", "File", "FilePath", "Orientation", "PAPER_EVENTS", "Paper", "PaperPoint",
           "Path", "PathFileError", "PathTable", "PlanarPath", "SeedLike", "Spline", "SplinePath", "Trajectory",
           "at_end", "constant_orientation", "end_time", "evaluate", "family_from_name", "family_table", "last_step",
           "paper_path", "paper_path_spec", "path_keys", "planar_path", "pose_at", "read_path", "row_steps", "sample",
           "sample_family", "sample_paths", "spline_path", "write_path"]
