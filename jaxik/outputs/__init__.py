"""The outputs a run writes after its summary: the Rerun recording (:data:`RECORDING`), the
seed's scenario, and ``inspect``'s replay of one row. The report lives in ``reports``
(``reports.REPORT``); ``run_sweep.py`` composes both (``reports.OUTPUTS``).

The names are resolved on first use (PEP 562), so that ``import jaxik`` does not load
rerun-sdk (0.3-0.4 s) for a user who never writes a recording.
"""

from __future__ import annotations

import importlib

_LAZY = {"RECORDING": "_recording", "Recording": "_recording", "record": "_recording",
         "recording_replays": "_recording", "start_scenario": "_recording", "paper_scenario": "_scenario"}
__all__ = sorted(_LAZY)


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(f"jaxik.outputs.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_LAZY))
