"""XLA compile options of jaxik's programs (the path draw, the batch kernel's chunks,
``jaxik.simulate``): XLA CPU's legacy fusion emitters on CPU, for float32 programs and the
float64 steps of the methods that list float64."""

from __future__ import annotations

import concurrent.futures
import functools
import os
import threading
from collections.abc import Callable, Hashable, Sequence

import jax
import jaxlib

from jaxik.core._registry import FLOAT_DTYPES, Method

# The jaxlib releases whose XLA CPU takes the option below (the range pyproject.toml pins):
# an unknown option fails the compile, so it is asked for only there.
LEGACY_FUSION_JAXLIB = ("0.10.",)


def legacy_fusion_options(dtype_name: str, devices: Sequence, dtypes: Sequence[str]) -> dict | None:
    """XLA CPU's legacy fusion emitters for a program in one of ``dtypes`` on CPU, unless
    ``XLA_FLAGS`` names the choice (the user's, or the CLI's, wins) or the jaxlib is not one
    known to take the option; else None (the defaults)."""
    if dtype_name not in dtypes or any(d.platform != "cpu" for d in devices):
        return None
    if "xla_cpu_use_fusion_emitters" in os.environ.get("XLA_FLAGS", ""):
        return None
    if not jaxlib.__version__.startswith(LEGACY_FUSION_JAXLIB):
        return None
    return {"xla_cpu_use_fusion_emitters": False}


def path_options(dtype_name: str, devices: Sequence) -> dict | None:
    """:func:`legacy_fusion_options` of the path draw and ``jaxik.sample``, in both float
    dtypes: their paths are bit-identical under both emitters (every family, in float32 and
    float64: tests/test_compile.py), the CLI has drawn float32 paths with these emitters
    since it set them for float32 sweeps, and they compile the draw with ~30 % less CPU."""
    return legacy_fusion_options(dtype_name, devices, FLOAT_DTYPES)


def kernel_compiler_options(method: Method, dtype_name: str, devices: Sequence) -> dict | None:
    """XLA options of one method's program (a chunk kernel, or ``simulate``'s scan): XLA
    CPU's legacy fusion emitters for a per-sample step on CPU in the dtypes the method
    lists (:attr:`jaxik.core._registry.Method.legacy_fusion`: float32 for every step, and
    float64 for the steps without a tangent), unless ``XLA_FLAGS`` names the choice (the
    user's, or the CLI's, wins).

    Why: the default (new) emitters compiled the gradient resolver's former forward-mode
    tangent of the IK into per-element calls of outlined functions, scalar code (its step
    ~5x the relay's, against ~2x with the legacy emitters; its slope is now written by
    hand: benchmarks/README.md, "The gradient resolver against the relay"), and they
    compile a step's program in about half the time (``simulate``'s relay scan: 3.3
    against 6.3 s in float32 under load; 2.1-2.5 against 4.5-5.0 s in float64). The
    relay's and the fixed base's float32 rows are bit-identical under both, and
    ``run_sweep.py`` already compiles every float32 sweep with them, so the library's
    float32 rows equal the CLI's for every step method. In float64 the relay's, the fixed
    base's and the preview's rows agree with the default emitters' to the last bit or one
    ulp (tests/test_compile.py); the gradient keeps the default emitters there (the legacy
    ones computed its former jax.jvp tangent wrong; its hand slope is right under both,
    tests/test_gradient.py, but its float64 rows under them are unchecked). Never for
    whole-path solvers (measured separately, benchmarks/bench_oracle.py)."""
    return legacy_fusion_options(dtype_name, devices, method.legacy_fusion) if method.is_step else None


def jit_with(fn: Callable, options: dict | None, *, static_argnums=(), static_argnames=()):
    """``jax.jit(fn, ...)`` compiled with XLA ``options`` (None: the defaults), one jitted
    function per (fn, options): for the programs whose options depend on the call's dtype
    (``jaxik.sample``, ``jaxik.simulate``), so that each keeps its own compile cache."""
    return _jit(fn, tuple(sorted((options or {}).items())), tuple(static_argnums), tuple(static_argnames))


@functools.lru_cache(maxsize=None)
def _jit(fn, options: tuple, static_argnums: tuple, static_argnames: tuple):
    return jax.jit(fn, static_argnums=static_argnums, static_argnames=static_argnames,
                   compiler_options=dict(options) or None)


_ONCE_LOCK = threading.Lock()
_ONCE: dict[Hashable, concurrent.futures.Future] = {}
# Finished entries kept (the oldest go first): a key holds its program's arguments (a file
# family's paths, say) alive, and running a finished compile again is only a cache hit.
ONCE_KEPT = 128


def once(key: Hashable, fn: Callable):
    """``fn()``, run once per ``key`` in this process and its result kept (the last
    :data:`ONCE_KEPT` finished keys): a caller that comes while another thread runs it
    waits for that result instead of running it again. For a
    program's compile (its executable is kept by its jitted function) and the shapes it is
    traced for, which the batch engine starts ahead in other threads: two threads tracing
    and compiling the same program would each hold the GIL for the trace and a core for the
    compile. A failure is raised to every waiting caller and forgotten, so a later call
    runs ``fn`` again."""
    with _ONCE_LOCK:
        fut = _ONCE.get(key)
        mine = fut is None
        if mine:
            for old in [k for k, f in _ONCE.items() if f.done()][: max(0, len(_ONCE) - ONCE_KEPT)]:
                del _ONCE[old]
            fut = _ONCE[key] = concurrent.futures.Future()
    if mine:
        try:
            fut.set_result(fn())
        except BaseException as e:
            with _ONCE_LOCK:
                del _ONCE[key]
            fut.set_exception(e)
            raise
    return fut.result()
