"""XLA compile options of jaxik's programs (the path draw, the batch kernel's chunks,
``jaxik.simulate``): XLA CPU's legacy fusion emitters for float32 work on CPU."""

from __future__ import annotations

import functools
import os
from collections.abc import Callable, Sequence

import jax
import jaxlib

from jaxik.core._registry import Method

# The jaxlib releases whose XLA CPU takes the option below (the range pyproject.toml pins):
# an unknown option fails the compile, so it is asked for only there.
LEGACY_FUSION_JAXLIB = ("0.10.",)


def float32_cpu_options(dtype_name: str, devices: Sequence) -> dict | None:
    """XLA CPU's legacy fusion emitters for a float32 program on CPU, unless ``XLA_FLAGS``
    names the choice (the user's, or the CLI's, wins) or the jaxlib is not one known to
    take the option; else None (the defaults). Used by the path draw directly (its paths
    are bit-identical under both, checked on every family's tiles; the CLI has drawn with
    these emitters since it set them for float32 sweeps; they compile it ~30 % faster), by
    ``jaxik.sample`` (bit-identical too) and by :func:`kernel_compiler_options` for the steps."""
    if dtype_name != "float32" or any(d.platform != "cpu" for d in devices):
        return None
    if "xla_cpu_use_fusion_emitters" in os.environ.get("XLA_FLAGS", ""):
        return None
    if not jaxlib.__version__.startswith(LEGACY_FUSION_JAXLIB):
        return None
    return {"xla_cpu_use_fusion_emitters": False}


def kernel_compiler_options(method: Method, dtype_name: str, devices: Sequence) -> dict | None:
    """XLA options of one method's program (a chunk kernel, or ``simulate``'s scan): XLA
    CPU's legacy fusion emitters for a float32 per-sample step on CPU, unless ``XLA_FLAGS``
    names the choice (the user's, or the CLI's, wins).

    Why: the default (new) emitters compile the gradient resolver's forward-mode tangent
    of the IK into per-element calls of outlined functions, scalar code: its step costs
    ~5x the relay's, against ~2x with the legacy emitters (benchmarks/README.md, "The
    gradient resolver"), and they compile a step's program in about half the time
    (``simulate``'s relay scan: 3.3 against 6.3 s, measured under load). The relay's and
    the fixed base's rows are bit-identical under both, and ``run_sweep.py`` already
    compiles every float32 sweep with them, so the library's float32 rows equal the CLI's
    for every step method (before, the gradient's differed in the last digits). Never for
    float64, where the legacy emitters compute a wrong tangent (tests/test_gradient.py),
    nor for whole-path solvers (measured separately, benchmarks/bench_oracle.py)."""
    return float32_cpu_options(dtype_name, devices) if method.is_step else None


def jit_with(fn: Callable, options: dict | None, *, static_argnums=(), static_argnames=()):
    """``jax.jit(fn, ...)`` compiled with XLA ``options`` (None: the defaults), one jitted
    function per (fn, options): for the programs whose options depend on the call's dtype
    (``jaxik.sample``, ``jaxik.simulate``), so that each keeps its own compile cache."""
    return _jit(fn, tuple(sorted((options or {}).items())), tuple(static_argnums), tuple(static_argnames))


@functools.lru_cache(maxsize=None)
def _jit(fn, options: tuple, static_argnums: tuple, static_argnames: tuple):
    return jax.jit(fn, static_argnums=static_argnums, static_argnames=static_argnames,
                   compiler_options=dict(options) or None)
