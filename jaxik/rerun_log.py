"""Rerun recordings of runs and sweeps (``recording.rrd``; open with ``rerun recording.rrd``).

Everything is sent column-wise (``send_columns`` with a ``TimeColumn``), one call per
entity, never a Python loop over time steps. Nothing here spawns a viewer or opens a
network connection: :func:`write_recording` streams to a file sink only.

Entity paths (``P`` is a run's prefix, e.g. ``runs/seed/fixed``):

- ``P/scene`` — the 3D root, ``RIGHT_HAND_Z_DOWN`` (docs/method.md, "Frames and forward kinematics": ``Oz`` points down);
  ``P/scene/arm/program`` (line strip base → shoulder → elbow → wrist → tool of the
  program q), ``P/scene/arm/joints`` (its five points), ``P/scene/arm/drive`` (the
  same strip for the drive-reached ``q_act``), ``P/scene/vehicle`` (a box above the base
  ``O' = (q7, 0, 0)``), ``P/scene/path/desired`` and ``P/scene/path/drawn`` (static
  strips of ``r*`` and of the drawn ``r_act``), ``P/scene/path/target`` and
  ``P/scene/path/tool`` (the moving desired and drawn tool points);
- ``P/q/q1`` … ``P/q/q7`` — the program signals (rad; q7 in m), one sample per step;
- ``P/J/J1`` … ``P/J/J6``, ``P/J/J`` (their max over the enabled ones, +inf → NaN)
  and ``P/J/J_th``;
- ``P/base/q7`` (program) and ``P/base/q7_act`` (drive), m;
- ``P/errors/contour`` (m) and ``P/errors/orientation`` (rad) under the drive model;
- ``P/events`` — text log: jumps, limit entries, the stop (see :func:`events`);
- ``P/info`` — markdown summary of the run.

Sweep overview (``setting`` timeline, sequence = the summary's ``setting`` column):
``overview/rates/<R>`` with ``overview/rates/<R>/lo`` and ``/hi`` for each rate of
:data:`jaxik._stats.RATES`; ``overview/<M>/{mean,mean_lo,mean_hi,median,p95,max}`` for
each real metric of :data:`jaxik._stats.REALS`; ``overview/n``; the same rates as static
bar charts ``overview/by_setting/<R>`` (a time-series view only plots the timeline that
the time panel shows, and the blueprint opens on ``time`` when runs are logged);
``overview/settings`` (text log, one line per setting, see :func:`setting_labels`) and
``overview/settings_table`` (markdown); the static histograms
``overview/hist/<H>/<method>`` (bar charts; ``<method>`` is ``all`` when the runs table
has no ``method`` column) with their bins in ``overview/hist/<H>/bins``, for ``H`` in
``base_travel``, ``contour_max``, ``jumps``. Findings: ``findings``.
"""

from __future__ import annotations

import functools
import math
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from jaxtyping import Float

from ._generator import STOP_REASONS
from ._params import ArmParams, GeneratorParams
from ._schema import INDICATOR_NAMES
from ._simulate import Run
from ._stats import RATES, REALS
from ._table import setting_columns
from ._trajectory import Trajectory

TIMELINE = "time"
SETTING_TIMELINE = "setting"
HISTOGRAMS = ("base_travel", "contour_max", "jumps")
HIST_BINS = 30
JOINT_NAMES = tuple(f"q{i}" for i in range(1, 8))

# Summary statistics of a real metric, in the order they are logged.
REAL_STATS = ("mean", "mean_lo", "mean_hi", "median", "p95", "max")

# Vehicle body drawn above the base point O' (z is down, so "above" is -z).
VEHICLE_HALF_SIZE = (0.3, 0.2, 0.08)

_JOINT_COLORS = [
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40),
    (148, 103, 189), (140, 86, 75), (227, 119, 194),
]
_METHOD_COLORS = {"fixed": (214, 39, 40), "relay": (44, 160, 44), "all": (31, 119, 180)}


def _path(*parts: str) -> str:
    return "/".join(p.strip("/") for p in parts if p.strip("/"))


def _time(t) -> rr.TimeColumn:
    # Round to whole nanoseconds ourselves: rerun truncates seconds * 1e9, which turns
    # float32 times like 0.02 into 19999999 ns.
    ns = np.round(np.asarray(t, np.float64) * 1e9).astype(np.int64)
    return rr.TimeColumn(TIMELINE, duration=ns.astype("timedelta64[ns]"))


def _scalars(rec: rr.RecordingStream, entity: str, index: rr.TimeColumn, values, name: str, color=None,
             width: float | None = None) -> None:
    values = np.asarray(values, np.float64)
    # The viewer cannot draw +-inf (an unreachable pose has J = +inf): show a gap instead.
    values = np.where(np.isfinite(values), values, np.nan)
    rec.log(entity, rr.SeriesLines(names=name, colors=color, widths=width), static=True)
    rec.send_columns(entity, indexes=[index], columns=rr.Scalars.columns(scalars=values))


# --------------------------------------------------------------------------- one run
def events(run: Run) -> list[tuple[float, str, str]]:
    """The run's events as ``(time, level, text)``, in time order.

    - every step k flagged in ``run.jump`` (per joint): ``"jump q4 +2.50 rad at 1.50 s"``,
      the size being ``q[k] − q[k−1]`` (a jump needs a previous emitted step, and the
      emitted steps of a run are contiguous, so ``k−1`` is the previous emitted one);
    - every ``run.limit_entry``: ``"limit q3 reached at 11.20 s (q3 = -1.58 rad)"``;
    - the stop, if any: ``"stop: dead end at 12.30 s"`` (names of
      :data:`jaxik.STOP_REASONS`).
    """
    t = np.asarray(run.t, np.float64)
    q = np.asarray(run.q, np.float64)
    q7 = np.asarray(run.q7, np.float64)
    q_all = np.concatenate([q, q7[:, None]], axis=1)
    out: list[tuple[int, int, float, str, str]] = []
    for k, i in np.argwhere(np.asarray(run.jump)):
        dq = q[k, i] - q[k - 1, i] if k > 0 else math.nan
        out.append((k, 0, t[k], "WARN", f"jump q{i + 1} {dq:+.2f} rad at {t[k]:.2f} s"))
    for k, i in np.argwhere(np.asarray(run.limit_entry)):
        unit = "m" if i == 6 else "rad"
        out.append((k, 1, t[k], "WARN",
                    f"limit q{i + 1} reached at {t[k]:.2f} s (q{i + 1} = {q_all[k, i]:+.2f} {unit})"))
    codes = np.asarray(run.stop_reason_at)
    for k in np.flatnonzero(codes):
        out.append((k, 2, t[k], "ERROR", f"stop: {STOP_REASONS[int(codes[k])]} at {t[k]:.2f} s"))
    out.sort(key=lambda e: (e[0], e[1]))
    return [(float(tt), level, text) for _, _, tt, level, text in out]


@functools.cache
def _joint_points_fn():
    import jax

    from ._kinematics import joint_points

    return jax.jit(jax.vmap(joint_points, in_axes=(0, 0, None)))


def _joint_points(
    q: Float[np.ndarray, "T 6"], q7: Float[np.ndarray, "T"], arm: ArmParams
) -> Float[np.ndarray, "T 5 3"]:
    return np.asarray(_joint_points_fn()(q, q7, arm), np.float64)


def _info_markdown(run: Run, label: str, J_th: float) -> str:
    m = run.summary()
    reason = STOP_REASONS[int(m["stop_reason"])]
    rows = [
        ("completed", m["completed"]), ("clean", m["clean"]), ("stop reason", reason),
        ("stop time, s", f"{m['stop_time']:.2f}"), ("progress", f"{m['progress']:.3f}"),
        ("jumps q1..q6", m["jumps"]), ("limit entries q1..q7", m["limit_entries"]),
        ("base travel, m", f"{m['base_travel']:.3f}"), ("max |q7|, m", f"{m['max_abs_q7']:.3f}"),
        ("contour error max, m", f"{m['contour_max']:.4g}"), ("contour error RMS, m", f"{m['contour_rms']:.4g}"),
        ("J_th", f"{J_th:g}"),
    ]
    body = "\n".join(f"| {k} | {v} |" for k, v in rows)
    return f"# {label or 'run'}\n\n| metric | value |\n|---|---|\n{body}\n"


def _check_run(run: Run, traj: Trajectory) -> int:
    if not isinstance(run, Run):
        raise ValueError(f"run must be a jaxik.Run (from jaxik.simulate), got {type(run).__name__}")
    if not isinstance(traj, Trajectory):
        raise ValueError(f"traj must be a jaxik.Trajectory, got {type(traj).__name__}")
    shape = np.shape(run.t)
    if len(shape) != 1:
        raise ValueError(f"one run at a time: run.t must be 1-D, got shape {shape}")
    if np.shape(traj.r) != (shape[0], 3):
        raise ValueError(f"traj.r must have shape ({shape[0]}, 3) to match the run, got {np.shape(traj.r)}")
    return shape[0]


def log_run(
    rec: rr.RecordingStream,
    prefix: str,
    run: Run,
    traj: Trajectory,
    arm: ArmParams | None = None,
    J_th: float = GeneratorParams.J_th,  # the declared default (jaxik._params)
    label: str = "",
) -> list[tuple[float, str, str]]:
    """Log one simulated run (:func:`jaxik.simulate`) under ``prefix`` on the ``time`` timeline.

    Args:
        rec: the recording stream.
        prefix: entity-path prefix of this run, e.g. ``"runs/seed/relay"``.
        run: one run (no batch axis), T steps.
        traj: the trajectory it followed (its ``r`` is the desired path).
        arm: the arm the run used (seed defaults when omitted).
        J_th: the generator's threshold, drawn as a line with the indicators.
        label: a human-readable title for the run's info document.

    Returns:
        The events logged to ``prefix/events`` (see :func:`events`).
    """
    arm = ArmParams() if arm is None else arm
    T = _check_run(run, traj)
    t = np.asarray(run.t, np.float64)
    r_des = np.asarray(traj.r, np.float64)
    p = prefix.strip("/")
    idx = _time(t)
    q = np.asarray(run.q, np.float64)
    q7 = np.asarray(run.q7, np.float64)
    q_act = np.asarray(run.q_act, np.float64)
    r_act = np.asarray(run.r_act, np.float64)
    emitted = np.asarray(run.emitted, bool)

    # 3D scene.
    scene = _path(p, "scene")
    rec.log(scene, rr.ViewCoordinates.RIGHT_HAND_Z_DOWN, static=True)
    pts = _joint_points(q, q7, arm)
    ok = np.all(np.isfinite(pts), axis=(1, 2))  # NaN before anything was emitted
    if ok.any():
        rec.log(_path(scene, "arm/program"), rr.LineStrips3D.from_fields(colors=[(255, 140, 0)], radii=[0.02]),
                static=True)
        rec.send_columns(_path(scene, "arm/program"), indexes=[_time(t[ok])],
                         columns=rr.LineStrips3D.columns(strips=pts[ok]))
        rec.log(_path(scene, "arm/joints"), rr.Points3D.from_fields(radii=[0.035], colors=[(60, 60, 60)]),
                static=True)
        rec.send_columns(_path(scene, "arm/joints"), indexes=[_time(t[ok])],
                         columns=rr.Points3D.columns(positions=pts[ok].reshape(-1, 3)).partition(np.full(ok.sum(), 5)))
    seen = np.cumsum(emitted) > 0  # the drives start on the first program
    act = _joint_points(q_act[:, :6], q_act[:, 6], arm)
    if seen.any():
        rec.log(_path(scene, "arm/drive"), rr.LineStrips3D.from_fields(colors=[(150, 150, 150, 160)], radii=[0.01]),
                static=True)
        rec.send_columns(_path(scene, "arm/drive"), indexes=[_time(t[seen])],
                         columns=rr.LineStrips3D.columns(strips=act[seen]))
    base = np.stack([q7, np.zeros(T), np.full(T, -VEHICLE_HALF_SIZE[2])], axis=1)
    good = np.isfinite(q7)
    rec.log(_path(scene, "vehicle"), rr.Boxes3D.from_fields(half_sizes=[VEHICLE_HALF_SIZE], colors=[(70, 110, 160)]),
            static=True)
    rec.send_columns(_path(scene, "vehicle"), indexes=[_time(t[good])],
                     columns=rr.Boxes3D.columns(centers=base[good]))
    rec.log(_path(scene, "path/desired"), rr.LineStrips3D([r_des], colors=[(31, 119, 180)], radii=[0.005]),
            static=True)
    if emitted.any():
        rec.log(_path(scene, "path/drawn"), rr.LineStrips3D([r_act[emitted]], colors=[(44, 160, 44)], radii=[0.005]),
                static=True)
    rec.log(_path(scene, "path/target"), rr.Points3D.from_fields(colors=[(31, 119, 180)], radii=[0.02]), static=True)
    rec.send_columns(_path(scene, "path/target"), indexes=[idx], columns=rr.Points3D.columns(positions=r_des))
    if seen.any():
        rec.log(_path(scene, "path/tool"), rr.Points3D.from_fields(colors=[(214, 39, 40)], radii=[0.025]), static=True)
        rec.send_columns(_path(scene, "path/tool"), indexes=[_time(t[seen])],
                         columns=rr.Points3D.columns(positions=r_act[seen]))

    # Signals.
    q_all = np.concatenate([q, q7[:, None]], axis=1)
    for i, name in enumerate(JOINT_NAMES):
        _scalars(rec, _path(p, "q", name), idx, q_all[:, i], name, _JOINT_COLORS[i])
    J = np.asarray(run.J, np.float64)
    for i, name in enumerate(INDICATOR_NAMES):
        _scalars(rec, _path(p, "J", name), idx, J[:, i], name, _JOINT_COLORS[i])
    _scalars(rec, _path(p, "J", "J"), idx, np.asarray(run.J_total), "J = max", (0, 0, 0), 1.0)
    _scalars(rec, _path(p, "J", "J_th"), idx, np.full(T, float(J_th)), "J_th", (128, 128, 128), 2.0)
    _scalars(rec, _path(p, "base", "q7"), idx, q7, "q7 program, m", _JOINT_COLORS[6])
    _scalars(rec, _path(p, "base", "q7_act"), idx, q_act[:, 6], "q7 drive, m", (150, 150, 150))
    _scalars(rec, _path(p, "errors", "contour"), idx, np.asarray(run.contour_error), "contour error, m",
             (214, 39, 40))
    _scalars(rec, _path(p, "errors", "orientation"), idx, np.asarray(run.orientation_error),
             "orientation error, rad", (148, 103, 189))

    ev = events(run)
    if ev:
        rec.send_columns(
            _path(p, "events"), indexes=[_time([e[0] for e in ev])],
            columns=rr.TextLog.columns(text=[e[2] for e in ev], level=[e[1] for e in ev]),
        )
    info = rr.TextDocument(_info_markdown(run, label, float(J_th)), media_type=rr.MediaType.MARKDOWN)
    rec.log(_path(p, "info"), info, static=True)
    return ev


# --------------------------------------------------------------------------- the sweep
def _setting_index(summary) -> np.ndarray:
    if "setting" in summary:
        s = summary["setting"].to_numpy()
        if np.issubdtype(s.dtype, np.integer):
            return s.astype(np.int64)
    return np.arange(len(summary), dtype=np.int64)


def _fmt(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.4g}"
    return str(v)


def setting_labels(summary) -> list[str]:
    """One line per summary row: ``"setting 3: relay J_th=0.9 q7_dot=0.3 dq7=0.01 family=planar"``.

    It names the method and family, ``J_th``, ``q7_dot`` and ``dq7``, and every other
    setting column that varies across the summary's rows.
    """
    idx = _setting_index(summary)
    shown = [c for c in ("J_th", "q7_dot", "dq7") if c in summary]
    shown += [c for c in setting_columns() if c in summary and c not in shown and c != "method"
              and summary[c].nunique(dropna=False) > 1]
    names = summary["setting"].astype(str).tolist() if "setting" in summary else [str(k) for k in idx]
    out = []
    for name, (_, row) in zip(names, summary.iterrows()):
        head = [f"setting {name}:"]
        if "method" in summary:
            head.append(str(row["method"]))
        params = [f"{c}={_fmt(row[c])}" for c in shown]
        if "family" in summary:
            params.append(f"family={row['family']}")
        out.append(" ".join(head + params))
    return out


def _settings_table(summary, labels: list[str]) -> str:
    lines = ["# Settings", "", "| setting | n | clean rate (95 % CI) | description |", "|---|---|---|---|"]
    for k, (_, row), lab in zip(_setting_index(summary), summary.iterrows(), labels):
        n = row["n"] if "n" in summary else ""
        clean = (f"{row['clean_rate']:.3f} [{row['clean_lo']:.3f}, {row['clean_hi']:.3f}]"
                 if "clean_rate" in summary else "")
        lines.append(f"| {k} | {n} | {clean} | {lab.split(':', 1)[1].strip()} |")
    return "\n".join(lines) + "\n"


def _histogram(x: np.ndarray, integer: bool) -> np.ndarray:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return np.array([0.0, 1.0])
    if integer and x.max() - x.min() < HIST_BINS:
        return np.arange(np.floor(x.min()), np.ceil(x.max()) + 2) - 0.5
    return np.histogram_bin_edges(x, bins=HIST_BINS)


def log_overview(rec: rr.RecordingStream, summary=None, runs=None) -> None:
    """Log the sweep overview: aggregates over the ``setting`` timeline and histograms.

    Args:
        rec: the recording stream.
        summary: the per-setting table of :func:`jaxik._stats.summarize` (or None).
        runs: the runs table (one row per trajectory × setting; or None), for the
            histograms of ``base_travel``, ``contour_max`` and ``jumps``.
    """
    if summary is not None and len(summary):
        idx = rr.TimeColumn(SETTING_TIMELINE, sequence=_setting_index(summary))

        def series(entity, col, name, color=None, width=None):
            values = summary[col].to_numpy(np.float64)
            values = np.where(np.isfinite(values), values, np.nan)
            rec.log(entity, rr.SeriesLines(names=name, colors=color, widths=width), static=True)
            rec.log(entity, rr.SeriesPoints(names=name, colors=color, marker_sizes=3.0), static=True)
            rec.send_columns(entity, indexes=[idx], columns=rr.Scalars.columns(scalars=values))

        for i, name in enumerate(RATES.values()):
            if f"{name}_rate" not in summary:
                continue
            color = _JOINT_COLORS[i % len(_JOINT_COLORS)]
            series(_path("overview/rates", name), f"{name}_rate", f"{name} rate", color, 2.0)
            for bound in ("lo", "hi"):
                if f"{name}_{bound}" in summary:
                    series(_path("overview/rates", name, bound), f"{name}_{bound}", f"{name} {bound}", color, 0.5)
            # Static copy per setting: visible whatever timeline the time panel shows.
            rec.log(_path("overview/by_setting", name),
                    rr.BarChart(summary[f"{name}_rate"].to_numpy(np.float64),
                                abscissa=_setting_index(summary).astype(np.float64), color=color), static=True)
        for m in REALS:
            for st in REAL_STATS:
                if f"{m}_{st}" in summary:
                    series(_path("overview", m, st), f"{m}_{st}", f"{m} {st}")
        if "n" in summary:
            series("overview/n", "n", "trajectories")
        labels = setting_labels(summary)
        rec.send_columns("overview/settings", indexes=[idx],
                         columns=rr.TextLog.columns(text=labels, level=["INFO"] * len(labels)))
        rec.log("overview/settings_table", rr.TextDocument(_settings_table(summary, labels),
                                                           media_type=rr.MediaType.MARKDOWN), static=True)

    if runs is not None and len(runs):
        groups = (list(runs.groupby("method", sort=True)) if "method" in runs else [("all", runs)])
        for h in HISTOGRAMS:
            if h not in runs:
                continue
            x_all = runs[h].to_numpy(np.float64)
            edges = _histogram(x_all, integer=h == "jumps")
            centres, widths = (edges[1:] + edges[:-1]) / 2, np.diff(edges)
            doc = [f"# {h}", "", f"bin edges: {', '.join(f'{e:.4g}' for e in edges)}", "",
                   "| group | n | counts |", "|---|---|---|"]
            for method, g in groups:
                x = g[h].to_numpy(np.float64)
                counts, _ = np.histogram(x[np.isfinite(x)], bins=edges)
                rec.log(_path("overview/hist", h, str(method)),
                        rr.BarChart(counts, abscissa=centres, widths=widths,
                                    color=_METHOD_COLORS.get(str(method), (127, 127, 127))), static=True)
                doc.append(f"| {method} | {len(x)} | {' '.join(str(int(c)) for c in counts)} |")
            rec.log(_path("overview/hist", h, "bins"),
                    rr.TextDocument("\n".join(doc) + "\n", media_type=rr.MediaType.MARKDOWN), static=True)


def log_findings(rec: rr.RecordingStream, markdown: str) -> None:
    """Log the report's findings as a markdown document at ``findings``."""
    rec.log("findings", rr.TextDocument(markdown, media_type=rr.MediaType.MARKDOWN), static=True)


# --------------------------------------------------------------------------- layout
def _run_views(p: str, name: str, compact: bool = False) -> list:
    p = p.strip("/")
    scene = rrb.Spatial3DView(origin=f"/{p}/scene", name=f"{name}: 3D")
    q = rrb.TimeSeriesView(origin=f"/{p}/q", name=f"{name}: q1..q7")
    J = rrb.TimeSeriesView(origin=f"/{p}/J", name=f"{name}: J1..J6, J_th")
    if compact:
        return [scene, q, J]
    base = rrb.TimeSeriesView(origin=f"/{p}", contents=[f"+ /{p}/base/**", f"+ /{p}/errors/**"],
                              name=f"{name}: q7, errors")
    log = rrb.TextLogView(origin=f"/{p}/events", name=f"{name}: events")
    info = rrb.TextDocumentView(origin=f"/{p}/info", name=f"{name}: summary")
    return [scene, q, J, base, log, info]


def blueprint(
    run_prefixes: Sequence[str] = (),
    *,
    names: Mapping[str, str] | None = None,
    pairs: Sequence[tuple] = (),
    overview: bool = True,
    findings: bool = True,
) -> rrb.Blueprint:
    """The layout: overview, one tab per run, side-by-side pairs, findings.

    Args:
        run_prefixes: prefixes of the runs logged with :func:`log_run`.
        names: optional tab titles by prefix (default: the prefix).
        pairs: ``(prefix_a, prefix_b)`` or ``(prefix_a, prefix_b, title)``, shown side by
            side (3D, q1..q7, indicators), e.g. the seed's scenario with the fixed base
            and with the relay generator: its figs. 6 and 8.
        overview: include the sweep overview tab.
        findings: include the findings tab.
    """
    names = dict(names or {})
    title = lambda p: names.get(p, p.strip("/"))  # noqa: E731
    tabs: list = []
    if overview:
        rates = rrb.TimeSeriesView(origin="/overview/rates", name="rates over the 'setting' timeline",
                                   contents=[f"+ /overview/rates/{r}" for r in RATES.values()])
        clean = rrb.TimeSeriesView(origin="/overview/rates/clean", name="clean rate, 95 % CI")
        by_setting = [rrb.BarChartView(origin=f"/overview/by_setting/{r}", name=f"{r} rate by setting")
                      for r in RATES.values()]
        reals = [rrb.TimeSeriesView(origin=f"/overview/{m}", name=m) for m in REALS]
        hists = [rrb.BarChartView(origin=f"/overview/hist/{h}", name=f"histogram: {h}", contents=[
            f"+ /overview/hist/{h}/**", f"- /overview/hist/{h}/bins"]) for h in HISTOGRAMS]
        bins = [rrb.TextDocumentView(origin=f"/overview/hist/{h}/bins", name=f"bins: {h}") for h in HISTOGRAMS]
        tabs.append(rrb.Tabs(
            rrb.Vertical(rrb.Horizontal(rates, clean, column_shares=[2, 1]), rrb.Grid(*by_setting, grid_columns=3),
                         row_shares=[1, 2], name="rates"),
            rrb.Grid(*reals, grid_columns=3, name="metrics over settings"),
            rrb.Vertical(rrb.Horizontal(*hists), rrb.Horizontal(*bins), row_shares=[3, 1], name="distributions"),
            rrb.Horizontal(rrb.TextDocumentView(origin="/overview/settings_table", name="settings table"),
                           rrb.TextLogView(origin="/overview/settings", name="settings log"), name="settings"),
            name="overview",
        ))
    for pair in pairs:
        a, b = pair[0], pair[1]
        name = pair[2] if len(pair) > 2 else f"{title(a)} vs {title(b)}"
        tabs.append(rrb.Horizontal(rrb.Vertical(*_run_views(a, title(a), compact=True), row_shares=[2, 1, 1]),
                                   rrb.Vertical(*_run_views(b, title(b), compact=True), row_shares=[2, 1, 1]),
                                   name=name))
    for p in run_prefixes:
        scene, q, J, base, log, info = _run_views(p, title(p))
        tabs.append(rrb.Horizontal(
            rrb.Vertical(scene, rrb.Horizontal(log, info), row_shares=[3, 1]),
            rrb.Vertical(q, J, base),
            column_shares=[1, 1], name=title(p),
        ))
    if findings:
        tabs.append(rrb.TextDocumentView(origin="/findings", name="findings"))
    timeline = TIMELINE if run_prefixes else SETTING_TIMELINE
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=0 if tabs else None), rrb.TimePanel(timeline=timeline),
                         collapse_panels=False)


# --------------------------------------------------------------------------- the file
_RUN_KEYS = ("prefix", "run", "traj", "arm", "J_th", "label")


def _as_run_spec(item) -> dict:
    if isinstance(item, Mapping):
        spec = dict(item)
    else:
        spec = dict(zip(_RUN_KEYS, item))
    missing = [k for k in ("prefix", "run", "traj") if k not in spec]
    if missing:
        raise ValueError(f"a trajectory entry needs {', '.join(missing)}; got keys {sorted(spec)}")
    spec.setdefault("arm", None)
    spec.setdefault("J_th", GeneratorParams.J_th)
    spec.setdefault("label", "")
    return spec


def write_recording(
    path,
    *,
    summary=None,
    runs=None,
    trajectories: Sequence = (),
    findings_md: str | None = None,
    pairs: Sequence[tuple] = (),
    application_id: str = "jaxik",
    recording_name: str | None = None,
) -> Path:
    """Write a complete ``.rrd`` file: overview, runs, findings and the blueprint.

    Args:
        path: the ``.rrd`` file to write (its folder must exist; an existing file is replaced).
        summary, runs: the summary and runs tables for :func:`log_overview` (optional).
        trajectories: entries ``(prefix, run, traj, arm, J_th, label)`` as tuples (the
            last three optional) or dicts with those keys, each logged with :func:`log_run`.
        findings_md: the report's findings (markdown), or None.
        pairs: prefixes shown side by side, see :func:`blueprint`.
        application_id: the Rerun application id (blueprints are kept per id).
        recording_name: the recording's name in the viewer (default: the file's stem).

    Returns:
        ``path`` as a :class:`pathlib.Path`. Open it with ``rerun <path>``.
    """
    path = Path(path)
    specs = [_as_run_spec(x) for x in trajectories]
    prefixes = [s["prefix"].strip("/") for s in specs]
    if len(set(prefixes)) != len(prefixes):
        raise ValueError(f"trajectory prefixes must be unique, got {prefixes}")
    for s in specs:  # fail before the file is opened
        _check_run(s["run"], s["traj"])
    known = set(prefixes)
    for pair in pairs:
        bad = [p for p in pair[:2] if p.strip("/") not in known]
        if bad:
            raise ValueError(f"pair {pair!r} names prefixes that were not logged: {bad}")
    bp = blueprint(
        prefixes, names={s["prefix"].strip("/"): s["label"] or s["prefix"].strip("/") for s in specs},
        pairs=[(a.strip("/"), b.strip("/"), *rest) for a, b, *rest in pairs],
        overview=summary is not None or runs is not None, findings=findings_md is not None,
    )
    if path.exists():
        path.unlink()
    rec = rr.RecordingStream(application_id, recording_id=uuid.uuid4())
    rec.save(path)  # the file sink must exist before anything is logged
    try:
        rec.send_recording_name(recording_name or path.stem)
        rec.send_blueprint(bp)
        log_overview(rec, summary, runs)
        for s in specs:
            log_run(rec, s["prefix"], s["run"], s["traj"], s["arm"], s["J_th"], s["label"])
        if findings_md is not None:
            log_findings(rec, findings_md)
        rec.flush()
    finally:
        rec.disconnect()  # closes the file sink and writes its footer
    if not path.exists():
        raise RuntimeError(f"Rerun wrote nothing to {path}: is logging disabled (RERUN=off)?")
    return path


# ---------------------------------------------------------------- issue 9: regret paths
# Kept apart from the views above (p12v reworks them): these only choose rows and build
# the ``trajectories`` / ``pairs`` entries that write_recording logs with log_run.
def regret_rows(runs, relay_setting: int, k: int):
    """The ``k`` worst-regret paths: oracle-feasible, but the relay setting's run not clean.

    Worst first = the paths with the most margin the relay threw away, i.e. the least
    ``J_star`` (the best base motion kept every indicator lowest), per family. Empty
    when the runs table has no oracle rows.
    """
    import pandas as pd

    if "feasible" not in runs or not (runs["method"] == "oracle").any() or k <= 0:
        return pd.DataFrame(columns=["family", "trajectory", "J_star"])
    orc = runs[runs["method"] == "oracle"]
    orc = orc[orc["setting"] == orc["setting"].min()]
    orc = orc[orc["feasible"].astype(float) == 1.0][["family", "trajectory", "J_star"]]
    rel = runs[(runs["setting"] == relay_setting) & ~runs["clean"].astype(bool)][["family", "trajectory"]]
    both = orc.merge(rel, on=["family", "trajectory"])
    return both.sort_values(["J_star", "family", "trajectory"]).head(k).reset_index(drop=True)


def regret_entries(rows, relay, oracle_settings, sample, simulate):
    """``(trajectories, pairs)`` for :func:`write_recording`: each regret path with the
    oracle's plan (``simulate`` of an ``oracle`` setting replays it through the shared
    step) beside the relay's motion. ``sample(family, trajectory, settings) -> Trajectory``."""
    trajs, pairs = [], []
    for rank, row in enumerate(rows.itertuples()):
        base = f"regret/{rank + 1}-{row.family}-{row.trajectory}"
        for name, st in (("oracle", oracle_settings), ("relay", relay)):
            traj = sample(row.family, int(row.trajectory), st)
            run = simulate(traj, st)
            label = f"{row.family} #{row.trajectory} ({name}), regret rank {rank + 1}, J* = {row.J_star:.3f}"
            trajs.append((f"{base}/{name}", run, traj, st.arm, float(np.asarray(st.gen.J_th)), label))
        pairs.append((f"{base}/oracle", f"{base}/relay",
                      f"regret {rank + 1}: {row.family} #{row.trajectory}, feasible (J* = {row.J_star:.3f}), relay not clean"))
    return trajs, pairs
