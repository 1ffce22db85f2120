"""XLA compile options (jaxik.core._compile): which programs take XLA CPU's legacy fusion
emitters, and, for every method that lists float64 in ``legacy_fusion``, its float64 rows
under them against the default emitters'."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jaxlib
import numpy as np
import pytest

import jaxik
from jaxik.core import _compile
from jaxik.core._compile import LEGACY_FUSION_JAXLIB, kernel_compiler_options
from jaxik.engine import _simulate
from jaxik.paths import _draw, _geometry

PIPE = Path(__file__).resolve().parents[1] / "sweeps" / "paths" / "pipe_follow.csv"


def test_once_runs_a_key_once_for_every_thread_and_runs_a_failed_key_again():
    import threading
    import time

    calls = []

    def slow():
        calls.append(1)
        time.sleep(0.05)  # the other threads arrive while it runs
        return len(calls)

    got = []
    threads = [threading.Thread(target=lambda: got.append(_compile.once(("test once", id(calls)), slow)))
               for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert got == [1, 1, 1, 1] and len(calls) == 1

    def fail():
        calls.append(1)
        raise RuntimeError("compile failed")

    with pytest.raises(RuntimeError, match="compile failed"):
        _compile.once(("test fail", id(calls)), fail)
    assert _compile.once(("test fail", id(calls)), lambda: "again") == "again"


def _legacy():
    return {"xla_cpu_use_fusion_emitters": False} if jaxlib.__version__.startswith(LEGACY_FUSION_JAXLIB) else None


def test_step_kernels_take_xla_cpus_legacy_emitters_in_the_dtypes_they_list(monkeypatch):
    """A per-sample step's programs on CPU compile with the legacy emitters in float32 (the
    CLI's choice for float32, benchmarks/README.md) and in float64 where the method lists it
    (not the gradient: a wrong tangent there); never a whole-path solver, nor when XLA_FLAGS
    names the choice."""
    cpu = jax.devices("cpu")
    relay, fixed, preview, gradient, oracle = (jaxik.methods.get(n) for n in
                                               ("relay", "fixed", "preview", "gradient", "oracle"))
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    for m in (relay, fixed, preview, gradient):
        assert kernel_compiler_options(m, "float32", cpu) == _legacy()
    for m in (relay, fixed, preview):
        assert kernel_compiler_options(m, "float64", cpu) == _legacy()
    assert kernel_compiler_options(gradient, "float64", cpu) is None
    assert kernel_compiler_options(oracle, "float32", cpu) is None
    assert kernel_compiler_options(oracle, "float64", cpu) is None
    for mine in ("--xla_cpu_use_fusion_emitters=true", "--xla_cpu_use_fusion_emitters=false"):
        monkeypatch.setenv("XLA_FLAGS", mine)
        assert kernel_compiler_options(gradient, "float32", cpu) is None
        assert kernel_compiler_options(relay, "float64", cpu) is None


def test_a_method_lists_only_float_dtypes():
    relay = jaxik.methods.get("relay")
    with pytest.raises(ValueError, match="legacy_fusion"):
        dataclasses.replace(relay, legacy_fusion=("float16",))


# The heavier layer: two compiles of each listed step (~2-4 s CPU each).
@pytest.mark.e2e
@pytest.mark.parametrize("name", [m.name for m in jaxik.methods.registered() if "float64" in m.legacy_fusion])
def test_float64_rows_under_the_legacy_emitters_are_the_default_emitters(name, monkeypatch):
    """A method that lists float64 in ``legacy_fusion`` gives, under XLA CPU's legacy
    emitters, the default emitters' float64 numbers: every integer and boolean equal, every
    real to a few ulps (the two fuse differently, and a fusion decides where a·b + c
    becomes an FMA: on the shipped sweeps in float64, 1 of 360 relay rows and 3 of 288
    preview rows differ, by one ulp)."""
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    method = jaxik.methods.get(name)
    if kernel_compiler_options(method, "float64", jax.devices()[:1]) is None:
        pytest.skip("this jaxlib's XLA CPU has no legacy fusion emitters option")
    base = jaxik.Settings(tool_speed=0.5)
    st = base if name == "relay" else dataclasses.replace(base, method=name)
    with jax.enable_x64(True):
        trajs = jaxik.sample_paths("seed_like", 5, np.arange(3), 301, 0.01, speed=0.5, dtype="float64")
        runs = {}
        for kind in ("legacy", "default"):
            if kind == "default":
                monkeypatch.setattr(_simulate, "kernel_compiler_options", lambda *a: None)
            runs[kind] = [jax.tree.map(np.asarray, jaxik.simulate(
                jaxik.Trajectory(t=trajs.t[i], r=trajs.r[i], a=trajs.a[i], b=trajs.b[i], s=trajs.s[i]), st))
                for i in range(3)]
    n_real = 0
    for a, b in zip(runs["legacy"], runs["default"]):
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
            if x.dtype.kind in "biu":
                np.testing.assert_array_equal(x, y)
            else:
                np.testing.assert_allclose(x, y, rtol=1e-14, atol=1e-15)
                n_real += 1
    assert n_real > 20  # the histories and the metrics, not an empty comparison


# The heavier layer: two compiles of each family's draw and sample (~2-3 s CPU each).
@pytest.mark.e2e
@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_paths_under_the_legacy_emitters_are_the_default_emitters_bit_for_bit(dtype, monkeypatch):
    """The path draw and ``jaxik.sample`` compile with the legacy emitters in both dtypes
    (``path_options``) because every family's paths are the same bits under both."""
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    if _compile.path_options(dtype, jax.devices()[:1]) is None:
        pytest.skip("this jaxlib's XLA CPU has no legacy fusion emitters option")
    fams = ["seed_like", "spline", "workspace", "paper", jaxik.paths.File(path=str(PIPE))]
    out = {}
    with jax.enable_x64(dtype == "float64"):
        for kind in ("legacy", "default"):
            if kind == "default":
                for mod in (_draw, _geometry):
                    monkeypatch.setattr(mod, "path_options", lambda *a: None)
            _draw._family_sampler.cache_clear()
            out[kind] = [jax.tree.map(np.asarray, jaxik.sample_paths(f, 5, np.arange(40), 201, 0.01, speed=0.7,
                                                                     dtype=dtype)) for f in fams]
    _draw._family_sampler.cache_clear()
    for f, a, b in zip(fams, out["legacy"], out["default"]):
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
            np.testing.assert_array_equal(x, y, err_msg=str(f))
