"""The Rerun recording: write a file from real runs and tables, read it back with
``rerun.chunk.RrdReader`` (rerun-sdk 0.41) and check paths, row counts and values."""

from __future__ import annotations

import uuid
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
from jaxik.engine._metrics import LEVELS
from jaxik.stats._stats import RATES, REALS, summarize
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


def _series(store, entity, timeline="time"):
    """(index, values (rows, lines)) of a plot entity: one instance per line."""
    idx, vals = _temporal(store, entity, "Scalars:scalars", timeline)
    return idx, np.array([[np.nan if x is None else x for x in v] for v in vals], float)


def _scalars(store, entity, timeline="time"):
    idx, vals = _series(store, entity, timeline)
    assert vals.shape[1] == 1
    return idx, vals[:, 0]


def test_entity_paths(case, store):
    per_run = ["scene", "scene/arm/program", "scene/arm/joints", "scene/arm/drive", "scene/vehicle",
               "scene/path/desired", "scene/path/drawn", "scene/path/target", "scene/path/tool", "info",
               "q", "J/indicators", "J/J_th", "base", "errors"]
    expected = {f"/{p}/{e}" for p in (FIXED, RELAY) for e in per_run}
    expected |= {f"/{FIXED}/events"} | {f"/{RELAY}/generator/{g}" for g in ("J_plus", "J_minus", "direction")}
    for name in RATES.values():
        expected |= {f"/overview/rates/{name}", f"/overview/rates/{name}/lo", f"/overview/rates/{name}/hi",
                     f"/overview/by_setting/{name}"}
    expected |= {f"/overview/levels/{lv}" for lv in LEVELS}
    expected |= {f"/overview/{m}/{s}" for m in REALS for s in rerun_log.REAL_STATS}
    expected |= {"/overview/n", "/overview/settings", "/overview/settings_table", "/findings"}
    for h in rerun_log.HISTOGRAMS:
        expected |= {f"/overview/hist/{h}/fixed", f"/overview/hist/{h}/relay", f"/overview/hist/{h}/bins"}
    paths = set(store) - {"/__properties"}
    # The relay had no event: no events entity; the fixed base has no probes: no generator signals.
    assert paths == expected


def test_logged_steps(case):
    fixed, relay = case["fixed"], case["relay"]
    stop = int(fixed.metrics.stop_step)
    hold = round(rerun_log.HOLD_S / DT)
    assert 0 < stop and rerun_log.logged_steps(fixed) == min(STEPS, stop + 1 + hold)
    assert int(relay.metrics.stop_step) == -1
    end = round(float(relay.metrics.path_time) / DT) + 1 + hold
    assert rerun_log.logged_steps(relay) == min(STEPS, end)


def test_run_signals(case, store):
    for prefix, run in ((FIXED, case["fixed"]), (RELAY, case["relay"])):
        end = rerun_log.logged_steps(run)
        t_ns = np.round(np.asarray(run.t, np.float64)[:end] * 1e9).astype(np.int64)
        q_all = np.concatenate([np.asarray(run.q), np.asarray(run.q7)[:, None]], axis=1)[:end]
        idx, q = _series(store, f"/{prefix}/q")
        assert q.shape == (end, 7)
        np.testing.assert_array_equal(idx, t_ns)
        np.testing.assert_allclose(q, q_all, rtol=0, atol=1e-6, equal_nan=True)
        assert q[0, 0] == pytest.approx(float(run.q[0, 0]), abs=1e-7)
        _, J = _series(store, f"/{prefix}/J/indicators")
        np.testing.assert_allclose(J[:, :6], np.asarray(run.J)[:end], atol=1e-6, equal_nan=True)
        # +inf (an unreachable step) is logged as a gap.
        want = np.asarray(run.J_total, np.float64)[:end]
        np.testing.assert_allclose(J[:, 6], np.where(np.isfinite(want), want, np.nan), atol=1e-6, equal_nan=True)
        idx_th, J_th = _scalars(store, f"/{prefix}/J/J_th")
        np.testing.assert_allclose(J_th, 0.9)
        np.testing.assert_array_equal(idx_th, t_ns[[0, -1]])  # a constant: its two ends
        _, err = _series(store, f"/{prefix}/errors")
        np.testing.assert_allclose(err[:, 0], np.asarray(run.contour_error)[:end], atol=1e-7)
        names = _static(store, f"/{prefix}/q", "SeriesLines:names")
        assert names[3] == "q4 (rad)" and names[6] == "q7 (m)" and len(names) == 7
    # The fixed base stops unreachable after the step it last emitted; J = +inf there.
    _, J = _series(store, f"/{FIXED}/J/indicators")
    stop = int(case["fixed"].metrics.stop_step)
    assert 0 < stop < J.shape[0] and np.isnan(J[stop, 6])
    _, base = _series(store, f"/{RELAY}/base")
    assert np.ptp(base[:, 0]) > 0.5  # the relay moved the base
    # The relay's decision signals: its probes and its direction, every logged step.
    relay = case["relay"]
    end = rerun_log.logged_steps(relay)
    for name, field in (("J_plus", relay.J_plus), ("J_minus", relay.J_minus), ("direction", relay.direction)):
        _, v = _scalars(store, f"/{RELAY}/generator/{name}")
        want = np.asarray(field, np.float64)[:end]
        np.testing.assert_allclose(v, np.where(np.isfinite(want), want, np.nan), atol=1e-6, equal_nan=True)
    _, d = _scalars(store, f"/{RELAY}/generator/direction")
    assert set(np.unique(d)) <= {-1.0, 0.0, 1.0} and np.any(d != 0)


def test_run_scene(case, store):
    fixed, relay, traj, arm = case["fixed"], case["relay"], case["traj"], case["arm"]
    end = rerun_log.logged_steps(relay)
    ks = jaxik.outputs._rerun_run._scene_index(end, DT)
    assert ks[0] == 0 and ks[-1] == end - 1 and np.all(np.diff(ks)[:-1] == round(1 / (rerun_log.SCENE_HZ * DT)))
    idx, strips = _temporal(store, f"/{RELAY}/scene/arm/program", "LineStrips3D:strips")
    assert len(strips) == len(ks) and all(len(s) == 1 and len(s[0]) == 5 for s in strips)
    t_ns = np.round(np.asarray(relay.t, np.float64)[ks] * 1e9).astype(np.int64)
    np.testing.assert_array_equal(idx, t_ns)
    pts = np.asarray([s[0] for s in strips])  # (K, 5, 3): base, shoulder, elbow, wrist, tool
    q7 = np.asarray(relay.q7)[ks]
    np.testing.assert_allclose(pts[:, 0], np.stack([q7, 0 * q7, 0 * q7], 1), atol=1e-6)
    np.testing.assert_allclose(pts[:, 1, 2], arm.L1, atol=1e-6)  # the column points down (+z)
    # The program arm's tool point lies on the desired path.
    np.testing.assert_allclose(pts[:, 4], np.asarray(traj.r)[ks], atol=2e-4)
    _, joints = _temporal(store, f"/{RELAY}/scene/arm/joints", "Points3D:positions")
    assert len(joints) == len(ks) and all(len(j) == 5 for j in joints)
    np.testing.assert_allclose(np.asarray(joints), pts, atol=0)
    _, centers = _temporal(store, f"/{RELAY}/scene/vehicle", "Boxes3D:centers")
    np.testing.assert_allclose(np.asarray(centers)[:, 0, 0], q7, atol=1e-6)
    desired = _static(store, f"/{FIXED}/scene/path/desired", "LineStrips3D:strips")
    np.testing.assert_allclose(np.asarray(desired[0]), np.asarray(traj.r), atol=1e-6)
    drawn = _static(store, f"/{FIXED}/scene/path/drawn", "LineStrips3D:strips")
    n_emitted = int(fixed.metrics.n_emitted)
    assert len(drawn[0]) == n_emitted
    np.testing.assert_allclose(np.asarray(drawn[0]), np.asarray(fixed.r_act)[:n_emitted], atol=1e-6)
    # The 3D view says which line is which.
    assert _static(store, f"/{FIXED}/scene/path/desired", "LineStrips3D:labels") == ["desired path r*"]
    assert _static(store, f"/{FIXED}/scene/path/drawn", "LineStrips3D:labels") == ["drawn path (drives)"]
    assert _static(store, f"/{FIXED}/scene/path/drawn", "LineStrips3D:show_labels") == [True]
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
    q7 = float(run.q7[stop])
    assert text[-1] == (f"stop: unreachable at {t[stop]:.2f} s (J = inf (out of reach), J_th = 0.9, "
                        f"q7 = {q7:+.3f} m)") and level[-1] == "ERROR"
    assert idx[-1] == round(t[stop] * 1e9)
    assert sum(s.startswith("limit q") for s in text) == int(np.sum(run.limit_entry))
    assert [e[2] for e in rerun_log.events(run, 0.9)] == text
    assert rerun_log.events(case["relay"]) == []
    # The events are also in the run's summary document, whatever the time cursor.
    (info,) = _static(store, f"/{FIXED}/info", "TextDocument:text")
    assert f"- jump q4 {dq4:+.2f} rad at {t[k4]:.2f} s" in info and f"- {text[-1]}" in info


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
    # Histograms: each method's share of its own runs (3 fixed rows, 9 relay rows), so
    # each method's bars sum to 1 (every value is finite here).
    for h in rerun_log.HISTOGRAMS:
        for method in ("fixed", "relay"):
            share = _tensor(store, f"/overview/hist/{h}/{method}", "BarChart:values")
            assert share.sum() == pytest.approx(1.0)
    # jumps: one bar per integer count; every fixed-base row has the fixture's 3 jumps.
    share = _tensor(store, "/overview/hist/jumps/fixed", "BarChart:values")
    centres = _tensor(store, "/overview/hist/jumps/fixed", "BarChart:abscissa")
    n_jumps = runs.loc[runs.method == "fixed", "jumps"].to_numpy()
    assert np.all(n_jumps == 3)
    np.testing.assert_array_equal(centres, np.arange(4.0))
    np.testing.assert_array_equal(share, [0, 0, 0, 1])
    (bins,) = _static(store, "/overview/hist/jumps/bins", "TextDocument:text")
    assert "| fixed | 3 | 0 0 0 3 |" in bins
    by_setting = _tensor(store, "/overview/by_setting/clean", "BarChart:values")
    np.testing.assert_allclose(by_setting, summary["clean_rate"].to_numpy())
    np.testing.assert_array_equal(_tensor(store, "/overview/by_setting/clean", "BarChart:abscissa"), np.arange(4.0))


def test_levels_in_the_overview(case, store):
    runs = case["runs"]
    levels = rerun_log.level_rates(case["summary"], runs)
    for lv in LEVELS:
        counts = runs.groupby("setting")[lv].agg(["sum", "count"])
        k, n = counts["sum"].to_numpy(float), counts["count"].to_numpy(float)
        np.testing.assert_allclose(levels[f"{lv}_rate"], k / n)
        lo, hi = jaxik.stats.wilson(k, n)
        np.testing.assert_allclose(levels[f"{lv}_lo"], lo)
        np.testing.assert_allclose(levels[f"{lv}_hi"], hi)
        np.testing.assert_allclose(_tensor(store, f"/overview/levels/{lv}", "BarChart:values"), k / n)
    (table,) = _static(store, "/overview/settings_table", "TextDocument:text")
    row = levels.iloc[1]
    cells = " | ".join(f"{row[f'{lv}_rate']:.3f} [{row[f'{lv}_lo']:.3f}, {row[f'{lv}_hi']:.3f}]" for lv in LEVELS)
    assert f"| 1 | 1 | 3 | {cells} |" in table
    # A summary that has the level columns is used as is.
    fake = case["summary"].assign(smooth_rate=0.25, smooth_lo=0.1, smooth_hi=0.5)
    np.testing.assert_allclose(rerun_log.level_rates(fake, runs)["smooth_rate"], 0.25)



def _tensor(store, entity, component):
    """The 1-D tensor of a static bar-chart component."""
    for static, rb in store[entity]:
        if static and component in rb.schema.names:
            (cell,) = rb.column(component)[0].as_py()
            return np.asarray(cell["buffer"], float)
    raise AssertionError(f"no {component} at {entity}")


def _blueprint_tree(path):
    """The blueprint of an .rrd: entity path -> {component: value}, and the root container."""
    reader = RrdReader(path)
    (bp,) = reader.blueprints()
    ent: dict = defaultdict(dict)
    for chunk in reader.stream(store=bp):
        rb = chunk.to_record_batch()
        for col in rb.schema.names:
            if ":" in col:
                vals = [v for v in rb.column(col).to_pylist() if v is not None]
                if vals:
                    ent[chunk.entity_path][col] = vals[-1]
    (root,) = ent["/viewport"]["ViewportBlueprint:root_container"]  # a UUID as 16 bytes
    return ent, f"/container/{uuid.UUID(bytes=bytes(root))}"


def _children(ent, node):
    return ["/" + c for c in ent[node].get("ContainerBlueprint:contents", [])]


def _active(ent, node):
    """The active child of a tab container, else its first child."""
    kids = _children(ent, node)
    tab = ent[node].get("ContainerBlueprint:active_tab")
    if tab:
        return "/" + tab[0]
    return kids[0]


def _name(ent, node):
    for col in ("ViewBlueprint:display_name", "ContainerBlueprint:display_name"):
        if col in ent[node]:
            return ent[node][col][0]
    return None


def _has_data(store, origin, timeline):
    """Whether some entity at or under ``origin`` has static data or rows on ``timeline``."""
    for entity, batches in store.items():
        if entity == origin or entity.startswith(origin.rstrip("/") + "/"):
            for static, rb in batches:
                data = [c for c in rb.schema.names if ":" in c and not c.startswith("Series")]
                if data and (static or timeline in rb.schema.names):
                    return True
    return False


def test_findings_and_blueprint(case, store):
    assert _static(store, "/findings", "TextDocument:text") == [case["findings"]]
    assert _static(store, "/findings", "TextDocument:media_type") == ["text/markdown"]
    (info,) = _static(store, f"/{FIXED}/info", "TextDocument:text")
    assert info.startswith("# line, fixed base") and "unreachable" in info and "## Plot key" in info
    reader = RrdReader(case["path"])
    (rec,) = reader.recordings()
    assert rec.application_id == "jaxik"
    ent, root = _blueprint_tree(case["path"])
    # Tab order: findings first (and active), then the overview, the pair, the runs.
    tabs = _children(ent, root)
    assert [_name(ent, t) for t in tabs] == ["findings", "overview", "fixed vs relay", "line, fixed base",
                                             "line, relay"]
    assert _active(ent, root) == tabs[0]
    # The overview opens on a view with data on the time panel's timeline.
    (timeline,) = ent["/time_panel"]["TimePanelBlueprint:timeline"]
    assert timeline == "time"
    node = tabs[1]
    while node.startswith("/container/"):
        node = _active(ent, node) if ent[node]["ContainerBlueprint:container_kind"][0] == 1 else _children(ent, node)[0]  # 1: tabs
    (origin,) = ent[node]["ViewBlueprint:space_origin"]
    assert origin == "/overview/levels/completed" and _name(ent, node).startswith("completed rate by setting")
    assert _has_data(store, origin, timeline)
    # Whereas the 'setting'-timeline plots have no data on 'time' (why they are not first).
    assert not _has_data(store, "/overview/rates/clean", timeline)
    # Plots carry no legend over their lines; the events view shows level and text.
    views = {_name(ent, v): v for v in ent if v.startswith("/view/") and v.count("/") == 2}
    legend = ent[views["line, relay: q1..q7"] + "/PlotLegend"]
    assert legend["PlotLegend:visible"] == [False]
    cols = ent[views["line, fixed base: events (jump / limit / stop)"] + "/TextLogColumns"]
    shown = {c["kind"]: c["visible"] for c in cols["TextLogColumns:text_log_columns"]}
    assert shown == {2: True, 3: True, 1: False}  # log level, body shown; entity path hidden
    assert {"line, fixed base: 3D (blue: desired r*, green: drawn)", "line, relay: generator's decision signals",
            "histogram: base_travel (share of each method's runs)"} <= set(views)
    assert "line, fixed base: generator's decision signals" not in views  # the fixed base has none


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
