"""What a finished run hands its outputs, and the contract an output keeps.

The runs layer knows no output: :func:`jaxik.run_sweep` is given them
(``outputs=[...]``; the recording is :data:`jaxik.outputs.RECORDING`, the report
``reports.REPORT``, and ``run_sweep.py`` composes both). An output is any object with

- ``name``: its key in ``SweepResult.outputs`` and in meta.json's ``outputs``
  (its seconds as ``<name>_s``);
- ``files``: the names it writes into the folder (a subset of :data:`FOLDER_FILES`,
  which ``--force`` removes);
- ``stage``: what the progress line says while it writes;
- ``start(products)``: work to begin before any output writes, in the run's one
  background thread (:meth:`Products.background`), e.g. re-simulations that overlap
  the drawing of an output before it;
- ``write(products) -> dict``: write the files; the dict is kept as its result, and a
  ``"stats"`` entry in it is merged into meta.json.

Outputs are written in the order given; one may leave a product for a later one in
``products.shared`` (the report's ``findings_md`` opens the recording).
"""

from __future__ import annotations

import concurrent.futures
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path as FsPath
from typing import Any, Protocol

import pandas as pd

from jaxik.runs._folder import FOLDER_FILES  # noqa: F401  (the names --force removes, declared with the folder)
from jaxik.runs._sweep import Sweep


class Output(Protocol):
    name: str
    files: tuple[str, ...]
    stage: str

    def start(self, products: Products) -> None: ...

    def write(self, products: Products) -> dict: ...


@dataclass
class Products:
    """A finished run as its outputs see it (process 0): the folder, the sweep, the runs
    table's needed columns and the summary; ``paper``: show the seed's scenario."""

    out: FsPath
    sweep: Sweep
    runs: pd.DataFrame
    summary: pd.DataFrame
    paper: bool
    shared: dict = field(default_factory=dict)
    cost: dict = field(default_factory=dict)
    _pool: concurrent.futures.ThreadPoolExecutor | None = None
    _futures: dict = field(default_factory=dict)

    def background(self, key: str, fn: Callable, *args: Any, **kwargs: Any) -> concurrent.futures.Future:
        """``fn(*args, **kwargs)`` in the run's background thread, once per ``key`` (a second
        call returns the first's future); its seconds go to ``cost[key + "_s"]``."""
        if key not in self._futures:
            if self._pool is None:
                self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="jaxik-outputs")

            def timed():
                t0 = time.perf_counter()
                try:
                    return fn(*args, **kwargs)
                finally:
                    self.cost[f"{key}_s"] = time.perf_counter() - t0

            self._futures[key] = self._pool.submit(timed)
        return self._futures[key]

    def result(self, key: str):
        """The result of the background work ``key`` (its exception re-raised)."""
        return self._futures[key].result()

    def has(self, key: str) -> bool:
        return key in self._futures

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False)
