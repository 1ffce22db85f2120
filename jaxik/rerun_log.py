"""The Rerun recording's public functions (:mod:`jaxik.outputs._rerun_write` and the modules
it writes with: ``_rerun_run``, ``_rerun_overview``, ``_rerun_layout``; the regret paths'
rows and entries are :mod:`jaxik.outputs._recording`'s): the recording a run writes is
:data:`jaxik.outputs.RECORDING`; these log runs, the sweep's overview and findings into one."""

from jaxik.outputs._recording import regret_entries, regret_rows
from jaxik.outputs._rerun_layout import blueprint
from jaxik.outputs._rerun_overview import (
    HISTOGRAMS,
    REAL_STATS,
    level_rates,
    log_findings,
    log_overview,
    setting_labels,
)
from jaxik.outputs._rerun_run import HOLD_S, SCENE_HZ, events, generator_signals, log_run, logged_steps
from jaxik.outputs._rerun_write import write_recording

__all__ = ["HISTOGRAMS", "HOLD_S", "REAL_STATS", "SCENE_HZ", "blueprint", "events", "generator_signals", "level_rates",
           "log_findings", "log_overview", "log_run", "logged_steps", "regret_entries", "regret_rows",
           "setting_labels", "write_recording"]
