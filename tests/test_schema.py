"""The parameter schema and the method registry: one declaration, everything derived."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import jaxik
import jaxik.schema
import reports
from jaxik import SweepError, parse_sweep
from jaxik.schema import closed, param

ROOT = Path(__file__).resolve().parents[1]


def test_docs_settings_md_is_generated_from_the_schema():
    text = (ROOT / "docs" / "settings.md").read_text()
    assert text == jaxik.schema.settings_markdown(), "docs/settings.md is stale: python -m jaxik.schema > docs/settings.md"
    # Every sweep key is documented.
    for key in jaxik.sweeps.setting_keys():
        assert f"`{key}`" in text, key


def test_settings_to_columns_and_back():
    st = jaxik.Settings(
        arm=jaxik.ArmParams(L1=0.45, q_max=np.array([1.0, 1.1, 1.2, 1.3, 1.4, 1.5]), q7_max=2.5),
        gen=jaxik.GeneratorParams(J_th=0.8, q7_dot=0.2, dq7=0.02, indicators=np.array([1, 0, 1, 0, 0, 1], bool)),
        drive=jaxik.DriveParams(omega_max=np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]), v7_max=0.4),
        metric=jaxik.MetricParams(jump_speed=8.0, reversal_band=0.02), tool_speed=0.25, method="fixed")
    frame = jaxik.table.settings_frame([st])
    assert list(frame.columns) == jaxik.table.SETTING_COLUMNS
    row = frame.iloc[0]
    assert row["method"] == "fixed" and row["q3_max"] == 1.2 and row["omega6_max"] == 6.0 and not row["J2_on"]
    back = jaxik.table.settings_from_row(row)
    assert back.method == "fixed"
    for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(st)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_one_rule_for_an_empty_indicator_set():
    """A sweep's ``indicators = []`` is what GeneratorParams accepts: no indicator, J = −∞."""
    sw = parse_sweep("trajectories = 1\nsteps = 5\nindicators = []\n")
    gen = sw.build_settings()[0].gen
    np.testing.assert_array_equal(gen.indicators, np.zeros(6, bool))
    jaxik.GeneratorParams(indicators=np.zeros(6, bool))  # accepted too


@pytest.mark.parametrize("line, match", [
    ("segments = 2.7", r"family: seed_like.segments = 2.7: must be an integer"),
    ("segments = true", r"family: seed_like.segments = True: must be an integer"),
    ("segments = 0", r"seed_like.segments = 0: out of range, must lie in \[1, inf\]"),
    ('length = ["2", "3"]', r"seed_like.length must be a \(low, high\) pair of numbers, got \('2', '3'\)"),
    ("length = [1, 2, 3]", r"seed_like.length must be a \(low, high\) pair of numbers"),
    ("loop = 1.5", r"seed_like.loop = 1.5: out of range, must lie in \[0.0, 1.0\]"),
    ("orientation = { probability = true }", r"orientation.probability = True: must be a number"),
])
def test_family_parameters_are_strict(line, match):
    with pytest.raises(SweepError, match=match):
        parse_sweep(f"[family]\nname = 'seed_like'\n{line}\n", "s.toml")


def test_family_objects_refuse_coercion():
    with pytest.raises(ValueError, match=r"spline.waypoints = 2.0: must be an integer"):
        jaxik.Spline(waypoints=2.0)
    assert jaxik.SeedLike(segments=3, length=(1, 2)).length == (1, 2)


# ---------------------------------------------------------------- a method added in a test
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DriftParams:
    drift: float = param(0.1, range=closed(-1.0, 1.0), unit="m/s", doc="constant base speed")


def _drift_update(state, pose, settings, dt):
    # Emit the program at q7_k like the fixed base, then move the base at a constant speed.
    state, out = jaxik.methods.FIXED.update(state, pose, settings, dt)
    dq7 = jnp.where(state.stopped, 0.0, settings.params.drift * dt).astype(state.q7.dtype)
    return state._replace(q7=state.q7 + dq7), out


DRIFT = jaxik.methods.Method(
    "drift", "A test method: the base drifts at a constant speed.", params=DriftParams,
    init=jaxik.methods.FIXED.init, update=_drift_update, metrics=("final_q7",),
    finish=lambda state: {"final_q7": state.q7})

SWEEP = """
name = "drift"
trajectories = 3
steps = 40
dt = 0.02
worst = 0
[family]
name = "seed_like"
[[group]]
label = "fixed base"
method = "fixed"
[[group]]
label = "drift"
method = "drift"
[group.grid]
drift = [-0.5, 0.25]
"""


@pytest.fixture
def drift_method():
    jaxik.methods.register(DRIFT)
    yield DRIFT
    jaxik.methods.unregister("drift")


@pytest.mark.e2e  # a whole run with its report
def test_a_registered_method_runs_through_run_sweep(drift_method, tmp_path):
    with pytest.raises(SweepError, match=r"drift = 0.1: a parameter of method 'drift', but this setting's method is 'relay'"):
        parse_sweep("drift = 0.1\n", "s.toml")
    with pytest.raises(SweepError, match=r"drift\[1\] = 2.0: out of range, must lie in \[-1.0, 1.0\]"):
        parse_sweep("method = 'drift'\n[grid]\ndrift = [0.1, 2.0]\n", "s.toml")
    sweep = parse_sweep(SWEEP, "drift.toml")
    res = jaxik.run_sweep(sweep, tmp_path / "out", outputs=[reports.REPORT], paper=False)
    runs = pd.read_parquet(tmp_path / "out" / "runs.parquet")
    assert len(runs) == 9 and list(runs.groupby("setting").method.first()) == ["fixed", "drift", "drift"]
    fixed, drift = runs[runs.method == "fixed"], runs[runs.method == "drift"]
    assert fixed.drift.isna().all() and fixed.final_q7.isna().all()
    assert sorted(drift.drift.unique()) == [-0.5, 0.25]
    done = drift[drift.completed]
    assert len(done) > 0
    np.testing.assert_allclose(done.final_q7, done.drift * 40 * 0.02, rtol=1e-5)
    np.testing.assert_allclose(done.max_abs_q7, np.abs(done.drift) * 39 * 0.02, rtol=1e-5)
    assert (fixed.max_abs_q7 == 0).all()
    assert set(res.summary.method) == {"fixed", "drift"}
    md = (tmp_path / "out" / "report.md").read_text()
    assert "drift drift=-0.5" in md and "drift drift=0.25" in md
    # `python -m reports DIR` rebuilds the same report from the folder (its own summary).
    again = reports.build_report(tmp_path / "out", simulate_paper=False)
    assert again["md"].read_text() == md

