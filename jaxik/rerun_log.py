"""The Rerun recording's public functions (:mod:`jaxik.outputs._rerun`): the recording a
run writes is :data:`jaxik.outputs.RECORDING`; these log runs, the sweep's overview and
findings into one."""

from jaxik.outputs._rerun import (
    HISTOGRAMS,
    HOLD_S,
    REAL_STATS,
    SCENE_HZ,
    blueprint,
    events,
    generator_signals,
    level_rates,
    log_findings,
    log_overview,
    log_run,
    logged_steps,
    regret_entries,
    regret_rows,
    setting_labels,
    write_recording,
)

__all__ = ["HISTOGRAMS", "HOLD_S", "REAL_STATS", "SCENE_HZ", "blueprint", "events", "generator_signals", "level_rates",
           "log_findings", "log_overview", "log_run", "logged_steps", "regret_entries", "regret_rows",
           "setting_labels", "write_recording"]
