"""The Rerun recording: write a file from real runs and tables, read it back with
``rerun.chunk.RrdReader`` (rerun-sdk 0.41) and check paths, row counts and values."""

from __future__ import annotations

from collections import defaultdict

import jax
import numpy as np
import pandas as pd
import pyarrow as pa
import pytest
import rerun as rr
from rerun.chunk import RrdReader

import jaxik
from jaxik import rerun_log
from jaxik._stats import RATES, REALS, summarize
from jaxik.table import metrics_columns, settings_frame

FIXED, RELAY = "runs/line/fixed", "runs/line/relay"
STEPS, DT = 200, 0.02  # 4 s at 0.3 m/s along a 1.2 m line


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    # A horizontal line at y = 1.2 and depth 0.45 through x = 0: with the fixed base
    # W crosses the plane of a* = [0 1 0] and the column (alpha changes sign), so q4..q6
    # jump, and at x ~ +0.87 the line leaves the reach (unreachable stop). The relay
    # moves the base and stays clean.
    geom = jaxik.planar_path(1.2, [-0.3, 0.45], 0.0, [1.2], [0.0])
    traj = jaxik.sample(jaxik.Path(geom, jaxik.constant_orientation()), STEPS, DT, 0.3)
    arm = jaxik.ArmParams()
    gen_fixed = jaxik.GeneratorParams(enabled=False)
    gen_relay = jaxik.GeneratorParams(J_th=0.9)
    fixed = jaxik.simulate(traj, arm, gen_fixed)
    relay = jaxik.simulate(traj, arm, gen_relay)

    # A runs table in the product's vocabulary: the two real rows, then four settings of
    # three rows each made from them with different J_th and perturbed metrics.
    metrics = jax.tree.map(lambda *x: np.stack([np.asarray(v) for v in x]), fixed.metrics, relay.metrics)
    settings = settings_frame([jaxik.Settings(gen=gen_fixed), jaxik.Settings(gen=gen_relay)])
    base = pd.concat([pd.DataFrame(metrics_columns(metrics)), settings], axis=1)
    rng = np.random.default_rng(0)
    rows = []
    for setting, (src, J_th) in enumerate([(0, 0.9), (1, 0.9), (1, 0.8), (1, 0.95)]):
        for _ in range(3):
            row = base.iloc[src].copy()
            row["setting"], row["family"], row["J_th"] = setting, "planar", J_th
            row["base_travel"] = float(row["base_travel"]) + rng.uniform(0, 0.2) * src
            row["contour_max"] = float(row["contour_max"]) * rng.uniform(0.5, 1.5)
            rows.append(row)
    runs = pd.DataFrame(rows).reset_index(drop=True)
    summary = summarize(runs)
    findings = "# Findings\n\n- the relay completes the line cleanly; the fixed base jumps at 1.0 s."

    path = rerun_log.write_recording(
        tmp_path_factory.mktemp("rrd") / "recording.rrd",
        summary=summary, runs=runs, findings_md=findings,
        trajectories=[(FIXED, fixed, traj, arm, 0.9, "line, fixed base"),
                      dict(prefix=RELAY, run=relay, traj=traj, arm=arm, J_th=0.9, label="line, relay")],
        pairs=[(FIXED, RELAY, "fixed vs relay")],
    )
    return dict(path=path, traj=traj, arm=arm, fixed=fixed, relay=relay, runs=runs, summary=summary,
                findings=findings)


@pytest.fixture(scope="module")
def store(case):
    """Entity path -> list of (is_static, record batch)."""
    out = defaultdict(list)
    for chunk in RrdReader(case["path"]).stream():
        out[chunk.entity_path].append((chunk.is_static, chunk.to_record_batch()))
    return out


def _temporal(store, entity, component, timeline="time"):
    """(index values, component values as a python list) of an entity's temporal rows, in time order."""
    batches = [rb for static, rb in store[entity] if not static and component in rb.schema.names]
    assert batches, f"no temporal {component} at {entity}"
    idx = pa.concat_arrays([rb.column(timeline) for rb in batches])
    val = pa.concat_arrays([rb.column(component) for rb in batches])
    if pa.types.is_duration(idx.type):
        idx = idx.cast(pa.int64())
    idx = np.asarray(idx.to_numpy(zero_copy_only=False), np.int64)
    order = np.argsort(idx, kind="stable")
    values = val.to_pylist()  # one batch (list of instances) per row
    return idx[order], [values[i] for i in order]


def _temporal1(store, entity, component, timeline="time"):
    """Like :func:`_temporal` for rows of exactly one instance each, unwrapped."""
    idx, vals = _temporal(store, entity, component, timeline)
    assert all(len(v) == 1 for v in vals)
    return idx, [v[0] for v in vals]


def _static(store, entity, component):
    """The batch of a static component (the latest static write)."""
    for static, rb in reversed(store[entity]):
        if static and component in rb.schema.names:
            return rb.column(component).to_pylist()[-1]
    raise AssertionError(f"no static {component} at {entity}")


def _scalars(store, entity, timeline="time"):
    idx, vals = _temporal1(store, entity, "Scalars:scalars", timeline)
    return idx, np.array([np.nan if v is None else v for v in vals], float)


def test_entity_paths(case, store):
    per_run = (["scene", "scene/arm/program", "scene/arm/joints", "scene/arm/drive", "scene/vehicle",
                "scene/path/desired", "scene/path/drawn", "scene/path/target", "scene/path/tool", "info"]
               + [f"q/q{i}" for i in range(1, 8)] + [f"J/J{i}" for i in range(1, 7)]
               + ["J/J", "J/J_th", "base/q7", "base/q7_act", "errors/contour", "errors/orientation"])
    expected = {f"/{p}/{e}" for p in (FIXED, RELAY) for e in per_run}
    expected.add(f"/{FIXED}/events")
    for name in RATES.values():
        expected |= {f"/overview/rates/{name}", f"/overview/rates/{name}/lo", f"/overview/rates/{name}/hi",
                     f"/overview/by_setting/{name}"}
    expected |= {f"/overview/{m}/{s}" for m in REALS for s in rerun_log.REAL_STATS}
    expected |= {"/overview/n", "/overview/settings", "/overview/settings_table", "/findings"}
    for h in rerun_log.HISTOGRAMS:
        expected |= {f"/overview/hist/{h}/fixed", f"/overview/hist/{h}/relay", f"/overview/hist/{h}/bins"}
    paths = set(store) - {"/__properties"}
    assert paths == expected  # the relay run had no event: no events entity


def test_run_signals(case, store):
    for prefix, run in ((FIXED, case["fixed"]), (RELAY, case["relay"])):
        t_ns = np.round(np.asarray(run.t, np.float64) * 1e9).astype(np.int64)
        q_all = np.concatenate([np.asarray(run.q), np.asarray(run.q7)[:, None]], axis=1)
        for i in range(7):
            idx, q = _scalars(store, f"/{prefix}/q/q{i + 1}")
            assert len(q) == STEPS
            np.testing.assert_array_equal(idx, t_ns)
            np.testing.assert_allclose(q, q_all[:, i], rtol=0, atol=1e-6, equal_nan=True)
        _, q1 = _scalars(store, f"/{prefix}/q/q1")
        assert q1[0] == pytest.approx(float(run.q[0, 0]), abs=1e-7)
        for i in range(6):
            _, J = _scalars(store, f"/{prefix}/J/J{i + 1}")
            np.testing.assert_allclose(J, np.asarray(run.J)[:, i], atol=1e-6, equal_nan=True)
        _, J_th = _scalars(store, f"/{prefix}/J/J_th")
        np.testing.assert_allclose(J_th, 0.9)
        # +inf (an unreachable step) is logged as a gap.
        _, J_tot = _scalars(store, f"/{prefix}/J/J")
        want = np.asarray(run.J_total, np.float64)
        np.testing.assert_allclose(J_tot, np.where(np.isfinite(want), want, np.nan), atol=1e-6, equal_nan=True)
        _, err = _scalars(store, f"/{prefix}/errors/contour")
        np.testing.assert_allclose(err, np.asarray(run.contour_error), atol=1e-7)
        assert _static(store, f"/{prefix}/q/q4", "SeriesLines:names") == ["q4"]
    # The fixed base stops unreachable after the step it last emitted; J = +inf there.
    _, J_tot = _scalars(store, f"/{FIXED}/J/J")
    stop = int(case["fixed"].metrics.stop_step)
    assert 0 < stop < STEPS and np.isnan(J_tot[stop])
    _, q7 = _scalars(store, f"/{RELAY}/base/q7")
    assert np.ptp(q7) > 0.5  # the relay moved the base


def test_run_scene(case, store):
    fixed, relay, traj, arm = case["fixed"], case["relay"], case["traj"], case["arm"]
    _, strips = _temporal(store, f"/{RELAY}/scene/arm/program", "LineStrips3D:strips")
    assert len(strips) == STEPS and all(len(s) == 1 and len(s[0]) == 5 for s in strips)
    pts = np.asarray([s[0] for s in strips])  # (T, 5, 3): base, shoulder, elbow, wrist, tool
    q7 = np.asarray(relay.q7)
    np.testing.assert_allclose(pts[:, 0], np.stack([q7, 0 * q7, 0 * q7], 1), atol=1e-6)
    np.testing.assert_allclose(pts[:, 1, 2], arm.L1, atol=1e-6)  # the column points down (+z)
    # The program arm's tool point lies on the desired path.
    np.testing.assert_allclose(pts[:, 4], np.asarray(traj.r), atol=2e-4)
    _, joints = _temporal(store, f"/{RELAY}/scene/arm/joints", "Points3D:positions")
    assert len(joints) == STEPS and all(len(j) == 5 for j in joints)
    np.testing.assert_allclose(np.asarray(joints), pts, atol=0)
    _, centers = _temporal(store, f"/{RELAY}/scene/vehicle", "Boxes3D:centers")
    np.testing.assert_allclose(np.asarray(centers)[:, 0, 0], q7, atol=1e-6)
    desired = _static(store, f"/{FIXED}/scene/path/desired", "LineStrips3D:strips")
    np.testing.assert_allclose(np.asarray(desired[0]), np.asarray(traj.r), atol=1e-6)
    drawn = _static(store, f"/{FIXED}/scene/path/drawn", "LineStrips3D:strips")
    n_emitted = int(fixed.metrics.n_emitted)
    assert len(drawn[0]) == n_emitted
    np.testing.assert_allclose(np.asarray(drawn[0]), np.asarray(fixed.r_act)[:n_emitted], atol=1e-6)
    # Oz points down in the model frame (docs/method.md, "Frames and forward kinematics"): the 3D root says so.
    z_down = rr.components.ViewCoordinates.RIGHT_HAND_Z_DOWN.as_arrow_array().to_pylist()
    assert _static(store, f"/{FIXED}/scene", "ViewCoordinates:xyz") == z_down
    assert z_down != rr.components.ViewCoordinates.RIGHT_HAND_Z_UP.as_arrow_array().to_pylist()


def test_events(case, store):
    run = case["fixed"]
    n_events = int(np.sum(run.jump) + np.sum(run.limit_entry) + np.sum(np.asarray(run.stop_reason_at) != 0))
    assert n_events >= 4  # the fixture's fixed base jumps and stops
    idx, text = _temporal1(store, f"/{FIXED}/events", "TextLog:text")
    _, level = _temporal1(store, f"/{FIXED}/events", "TextLog:level")
    assert len(text) == n_events
    t = np.asarray(run.t, np.float64)
    k4 = int(np.flatnonzero(np.asarray(run.jump)[:, 3])[0])
    dq4 = float(run.q[k4, 3] - run.q[k4 - 1, 3])
    assert abs(dq4) > 2.0
    assert f"jump q4 {dq4:+.2f} rad at {t[k4]:.2f} s" in text
    stop = int(run.metrics.stop_step)
    assert text[-1] == f"stop: unreachable at {t[stop]:.2f} s" and level[-1] == "ERROR"
    assert idx[-1] == round(t[stop] * 1e9)
    assert sum(s.startswith("limit q") for s in text) == int(np.sum(run.limit_entry))
    assert [e[2] for e in rerun_log.events(run)] == text
    assert rerun_log.events(case["relay"]) == []


def test_overview(case, store):
    summary, runs = case["summary"], case["runs"]
    assert len(summary) == 4
    idx, clean = _scalars(store, "/overview/rates/clean", timeline="setting")
    np.testing.assert_array_equal(idx, summary["setting"].to_numpy())
    np.testing.assert_allclose(clean, summary["clean_rate"].to_numpy())
    assert clean[0] == 0 and clean[1] == 1  # fixed base rows are not clean, relay rows are
    _, hi = _scalars(store, "/overview/rates/jump/hi", timeline="setting")
    np.testing.assert_allclose(hi, summary["jump_hi"].to_numpy())
    _, p95 = _scalars(store, "/overview/base_travel/p95", timeline="setting")
    np.testing.assert_allclose(p95, summary["base_travel_p95"].to_numpy())
    _, labels = _temporal1(store, "/overview/settings", "TextLog:text", timeline="setting")
    assert len(labels) == 4
    assert labels[0].startswith("setting 0: fixed J_th=0.9 ")
    assert labels[2].startswith("setting 2: relay J_th=0.8 ") and "family=planar" in labels[2]
    for h in rerun_log.HISTOGRAMS:
        for method in ("fixed", "relay"):
            counts = _tensor(store, f"/overview/hist/{h}/{method}", "BarChart:values")
            assert counts.sum() == int((runs["method"] == method).sum())
    # jumps: one bar per integer count; every fixed-base row has the fixture's 3 jumps.
    counts = _tensor(store, "/overview/hist/jumps/fixed", "BarChart:values")
    centres = _tensor(store, "/overview/hist/jumps/fixed", "BarChart:abscissa")
    n_jumps = runs.loc[runs.method == "fixed", "jumps"].to_numpy()
    assert np.all(n_jumps == 3)
    np.testing.assert_array_equal(centres, np.arange(4.0))
    np.testing.assert_array_equal(counts, [0, 0, 0, 3])
    by_setting = _tensor(store, "/overview/by_setting/clean", "BarChart:values")
    np.testing.assert_allclose(by_setting, summary["clean_rate"].to_numpy())


def _tensor(store, entity, component):
    """The 1-D tensor of a static bar-chart component."""
    for static, rb in store[entity]:
        if static and component in rb.schema.names:
            (cell,) = rb.column(component)[0].as_py()
            return np.asarray(cell["buffer"], float)
    raise AssertionError(f"no {component} at {entity}")


def test_findings_and_blueprint(case, store):
    assert _static(store, "/findings", "TextDocument:text") == [case["findings"]]
    assert _static(store, "/findings", "TextDocument:media_type") == ["text/markdown"]
    (info,) = _static(store, f"/{FIXED}/info", "TextDocument:text")
    assert info.startswith("# line, fixed base") and "unreachable" in info
    reader = RrdReader(case["path"])
    (rec,) = reader.recordings()
    assert rec.application_id == "jaxik"
    (bp,) = reader.blueprints()
    names = set()
    for chunk in reader.stream(store=bp):
        rb = chunk.to_record_batch()
        for col in ("ViewBlueprint:display_name", "ContainerBlueprint:display_name"):
            if col in rb.schema.names:
                names |= {v[0] for v in rb.column(col).to_pylist() if v}
    assert {"overview", "fixed vs relay", "line, fixed base", "line, relay", "findings",
            "line, fixed base: 3D", "line, relay: J1..J6, J_th", "histogram: base_travel"} <= names


def test_write_recording_rejects_bad_input(case, tmp_path):
    run, traj = case["relay"], case["traj"]
    with pytest.raises(ValueError, match="unique"):
        rerun_log.write_recording(tmp_path / "a.rrd", trajectories=[("x", run, traj), ("x/", run, traj)])
    with pytest.raises(ValueError, match="not logged"):
        rerun_log.write_recording(tmp_path / "b.rrd", trajectories=[("x", run, traj)], pairs=[("x", "y")])
    with pytest.raises(ValueError, match="needs traj"):
        rerun_log.write_recording(tmp_path / "c.rrd", trajectories=[dict(prefix="x", run=run)])
    short = jaxik.Trajectory(t=traj.t[:10], r=traj.r[:10], a=traj.a[:10], b=traj.b[:10])
    with pytest.raises(ValueError, match="match the run"):
        rerun_log.write_recording(tmp_path / "d.rrd", trajectories=[("x", run, short)])
