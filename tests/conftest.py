import dataclasses
import importlib.util
import os
from pathlib import Path

import jax
import numpy as np
import pytest

# Two host devices so that sharding is exercised on any CI machine (set before any
# backend is initialised; the product itself uses one device per core).
jax.config.update("jax_num_cpu_devices", 2)

# One persistent compile cache for the whole session, shared with every subprocess the
# tests start (run_sweep.py reads JAXIK_CACHE). Most of the suite's time is compiling:
# a fresh ``jax.jit`` closure, a second module and each CLI subprocess would otherwise
# compile the same kernels again; the cache is keyed by the program, so identical
# programs hit it whoever compiles them. JAXIK_TEST_CACHE picks the folder ("off": none;
# default: the product's own cache folder, so a second run starts warm).
_cache = os.environ.get("JAXIK_TEST_CACHE", str(Path.home() / ".cache" / "jaxik" / "xla"))
if _cache != "off":
    os.environ["JAXIK_CACHE"] = _cache
    jax.config.update("jax_compilation_cache_dir", _cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.3)
else:
    os.environ["JAXIK_CACHE"] = "off"

import jaxik  # noqa: E402 - after the host devices and the cache are configured


# ---------------------------------------------------------------- the CLI in this process
@pytest.fixture(scope="session")
def main():
    """``run_sweep.py``'s ``main`` loaded in this process (no interpreter start, no compile):
    for the options and inputs refused before a folder or a kernel exists."""
    spec = importlib.util.spec_from_file_location("run_sweep_cli", Path(__file__).resolve().parents[1] / "run_sweep.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.main


# ---------------------------------------------------------------- shared batches
# One tiny batch of relay, oracle and gradient rows on the same workspace paths, shared
# by the files that check those methods' rows (test_methods_batch, test_not_assessed):
# each compiled kernel and the oracle's solve are paid once per test process.
class MethodsBatch:
    N, STEPS, DT, SEED = 8, 101, 0.01, 3
    # A faster tool than the default (1 m/s): the short runs still cross trouble.
    BASE = jaxik.Settings(tool_speed=1.0)
    RELAY, ORACLE = BASE, dataclasses.replace(BASE, method="oracle")
    GRADIENT = dataclasses.replace(BASE, method="gradient", params=jaxik.GradientParams(k=10.0))
    SETTINGS = [RELAY, ORACLE, GRADIENT]


@pytest.fixture(scope="session")
def methods_batch() -> MethodsBatch:
    """``MethodsBatch`` with ``runs`` (its ``SETTINGS`` on ``N`` workspace paths) and
    ``trajs`` (the paths sampled as the rows ran them)."""
    m = MethodsBatch()
    m.runs = jaxik.run_batch("workspace", m.N, m.SETTINGS, seed=m.SEED, steps=m.STEPS, dt=m.DT)
    m.trajs = jaxik.sample_paths("workspace", m.SEED, np.arange(m.N), m.STEPS, m.DT, speed=1.0)
    return m


# ---------------------------------------------------------------- which worker runs what
# The compiled programs live in each worker process (the persistent cache helps a second
# worker only once the first has written a program): files that compile the same
# programs, or share a session fixture, run in one worker (pyproject.toml: --dist
# loadgroup), and the heaviest groups start first so that the two workers finish
# together (their order: by the cold run's --durations). A file not named here is its
# own group.
GROUPS = {
    # simulate in float32 on the 512-step bucket (fixed, relay) and the seed's scenario
    # (3072-step bucket) in float32 and float64; the gradient's seed scenario
    "paper-scenario": ("test_reports", "test_rerun_log", "test_paper_scenario", "test_levels", "test_gradient"),
    # float64 runs of 512 steps through simulate (fixed, relay) and the batch kernel
    "simulate-f64": ("test_batch", "test_reference", "test_metrics_history"),
    # the session's MethodsBatch (relay, oracle, gradient kernels and the oracle's solve)
    "methods-batch": ("test_methods_batch", "test_not_assessed"),
    # run folders of tests/test_faults.py's sweep shape (one fixed-base kernel)
    "folder-runs": ("test_faults", "test_group_counts"),
    # the oracle's small grids
    "oracle": ("test_oracle", "test_oracle_drive"),
}
FIRST = ("paper-scenario", "simulate-f64", "methods-batch", "test_families", "oracle")


def _group(item) -> str:
    stem = Path(str(item.fspath)).stem
    return next((g for g, files in GROUPS.items() if stem in files), stem)


def pytest_collection_modifyitems(config, items):
    for item in items:
        item.add_marker(pytest.mark.xdist_group(_group(item)))
    # Stable: within a group, and among the groups not in FIRST, the collection order.
    rank = {g: i for i, g in enumerate(FIRST)}
    items.sort(key=lambda it: rank.get(_group(it), len(FIRST)))
