"""Robustness reports of a sweep: ``python -m reports DIR`` or :func:`build_report`.

``DIR/runs.parquet`` (one row per (trajectory, setting), columns of :mod:`jaxik.table`)
becomes ``DIR/report.html`` (self-contained) and ``DIR/report.md`` with ``DIR/figures/*.png``.
"""

from __future__ import annotations

import importlib

# Resolved on first use, so that ``python -m reports`` can refuse a bad folder before
# JAX and matplotlib are imported.
_LAZY = {"build_report": "_build", "findings_markdown": "_build", "load_runs": "_load", "ReportError": "_load",
         "REPORT": "_output", "OUTPUTS": "_output", "Report": "_output"}
__all__ = sorted(_LAZY)


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_LAZY))
