"""Interval estimates, the per-setting summary and the choice of representative settings."""

from jaxik.stats._select import RELAY_AXES, best_setting, generator_columns, is_seed_setting, matched_fixed, reference_pair, representatives, seed_generator
from jaxik.stats._stats import DRIVE_SLACK, LEVELS, RATES, assessed_levels, REALS, SPREADS, derived_columns, mean_interval, summarize, t_quantile, wilson

__all__ = ["RELAY_AXES", "DRIVE_SLACK", "LEVELS", "RATES", "REALS", "SPREADS", "assessed_levels", "best_setting", "derived_columns", "generator_columns", "is_seed_setting", "matched_fixed",
           "mean_interval", "reference_pair", "representatives", "seed_generator", "summarize", "t_quantile", "wilson"]
