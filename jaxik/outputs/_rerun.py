"""Rerun recordings of runs and sweeps (``recording.rrd``; open with ``rerun recording.rrd``).

Everything is sent column-wise (``send_columns`` with a ``TimeColumn``), one call per
entity; the lines of one plot share one entity (a multi-instance ``Scalars``) and so one
time column. Nothing here spawns a viewer or opens a network connection:
:func:`write_recording` streams to a file sink only. What keeps a file small: a run's
signals end :data:`HOLD_S` after it stops or its path ends (:func:`logged_steps`), its 3D
scene is sampled at :data:`SCENE_HZ`, constants are two points.

Entity paths (``P`` is a run's prefix, e.g. ``runs/seed/fixed``):

- ``P/scene`` — the 3D root, ``RIGHT_HAND_Z_DOWN`` (docs/method.md, "Frames and forward kinematics": ``Oz`` points down);
  ``P/scene/arm/program`` (line strip base → shoulder → elbow → wrist → tool of the
  program q), ``P/scene/arm/joints`` (its five points), ``P/scene/arm/drive`` (the
  same strip for the drive-reached ``q_act``), ``P/scene/vehicle`` (a box above the base
  ``O' = (q7, 0, 0)``), ``P/scene/path/desired`` and ``P/scene/path/drawn`` (static
  strips of ``r*`` and of the drawn ``r_act``, labelled "desired path r*" and "drawn
  path (drives)"), ``P/scene/path/target`` and ``P/scene/path/tool`` (the moving
  desired and drawn tool points);
- ``P/q`` — the program q1..q7 (rad; q7 in m), one line each, one sample per step;
- ``P/J/indicators`` — J1..J6 and J (their max over the enabled ones, +inf → NaN);
  ``P/J/J_th``;
- ``P/base`` — q7 program and drive, m; ``P/errors`` — contour (m) and orientation
  (rad) error under the drive model;
- ``P/generator/<S>`` — the method's decision signals (:func:`generator_signals`): the
  relay's ``J_plus``, ``J_minus``, ``direction``; the gradient's ``phi``, ``dphi_dq7``,
  ``direction``;
- ``P/events`` — text log: jumps, limit entries, the stop (see :func:`events`);
- ``P/info`` — markdown: the run's levels and metrics, its events, the plot key.

Sweep overview: static bar charts over the summary rows (on any timeline)
``overview/levels/<L>`` for each success level of :data:`jaxik.engine._metrics.LEVELS`
(:func:`level_rates`) and ``overview/by_setting/<R>`` for each rate of
:data:`jaxik.stats._stats.RATES`; ``overview/settings_table`` (markdown: each setting's level
rates with 95 % intervals and n); on the ``setting`` timeline (sequence = the summary's
``setting`` column) ``overview/rates/<R>`` with ``/lo`` and ``/hi``,
``overview/<M>/{mean,mean_lo,mean_hi,median,p95,max}`` for each real metric of
:data:`jaxik.stats._stats.REALS`, ``overview/n`` and ``overview/settings`` (text log, see
:func:`setting_labels`); the static histograms ``overview/hist/<H>/<method>`` (each
method's share of its own runs per bin; ``<method>`` is ``all`` when the runs table has
no ``method`` column) with their bins and counts in ``overview/hist/<H>/bins``, for
``H`` in ``base_travel``, ``contour_max``, ``jumps``. Findings: ``findings``, the first tab.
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

from jaxik.core._program import STOP_REASONS
from jaxik.engine._metrics import LEVELS
from jaxik.core._params import ArmParams, GeneratorParams
from jaxik.core._schema import INDICATOR_NAMES
from jaxik.engine._simulate import Run
from jaxik.stats._stats import RATES, REALS
from jaxik.batch._table import setting_columns
from jaxik.core._trajectory import Trajectory
from jaxik.core._kinematics import joint_points
from jaxik.stats._stats import wilson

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
_METHOD_COLORS = {"fixed": (214, 39, 40), "relay": (44, 160, 44), "gradient": (148, 103, 189),
                  "oracle": (140, 86, 75), "all": (31, 119, 180)}
_LEVEL_COLORS = {"completed": (127, 127, 127), "clean": (31, 119, 180), "smooth": (44, 160, 44),
                 "drivable": (214, 39, 40)}
_GEN_COLORS = [(31, 119, 180), (255, 127, 14), (0, 0, 0)]
DESIRED_COLOR, DRAWN_COLOR = (31, 119, 180), (44, 160, 44)

# Signals are logged up to HOLD_S after a run stops or its path ends (the rest repeats
# its last state), the 3D scene at SCENE_HZ (scrubbing needs no more; the plots keep
# every step, where jumps and reversals are visible): most of a recording's bytes.
HOLD_S = 1.0
SCENE_HZ = 25.0
EVENTS_IN_INFO = 20

# Plots carry no legend (a legend is drawn inside the plot and covers its lines; hover a
# line for its name): their colours are listed in each run's summary document.
PLOT_KEY = """\
- **q1..q7**: q1 blue, q2 orange, q3 green, q4 red, q5 purple, q6 brown, q7 pink (m)
- **J1..J6**: the same colours as q1..q6; **J** (max of the enabled) black, thick; **J_th** grey
- **base**: q7 program pink, q7 drive grey; **errors**: contour red (m), orientation purple (rad)
- **generator**: relay J+ blue, J- orange, direction black; gradient Φ blue, ∂Φ/∂q7 orange
- **3D**: desired path r* blue (labelled), drawn path green (labelled), program arm orange,
  drive arm grey, tool point red, target point blue, vehicle box steel blue"""


def _path(*parts: str) -> str:
    return "/".join(p.strip("/") for p in parts if p.strip("/"))


def _time(t) -> rr.TimeColumn:
    # Round to whole nanoseconds ourselves: rerun truncates seconds * 1e9, which turns
    # float32 times like 0.02 into 19999999 ns.
    ns = np.round(np.asarray(t, np.float64) * 1e9).astype(np.int64)
    return rr.TimeColumn(TIMELINE, duration=ns.astype("timedelta64[ns]"))


# --------------------------------------------------------------------------- one run
def events(run: Run, J_th: float | None = None) -> list[tuple[float, str, str]]:
    """The run's events as ``(time, level, text)``, in time order.

    - every step k flagged in ``run.jump`` (per joint): ``"jump q4 +2.50 rad at 1.50 s"``,
      the size being ``q[k] − q[k−1]`` (a jump needs a previous emitted step, and the
      emitted steps of a run are contiguous, so ``k−1`` is the previous emitted one);
    - every ``run.limit_entry``: ``"limit q3 reached at 11.20 s (q3 = -1.58 rad)"``;
    - the stop, if any: ``"stop: dead end at 12.30 s (J = 0.93, J+ = 0.95, J- = 0.94)"``
      (names of :data:`jaxik.STOP_REASONS`; the indicators where they are finite, and
      ``J_th`` when given).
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
    J = np.asarray(run.J_total, np.float64)
    Jp, Jm = np.asarray(run.J_plus, np.float64), np.asarray(run.J_minus, np.float64)
    for k in np.flatnonzero(codes):
        ctx = [f"J = {J[k]:.3f}" if np.isfinite(J[k]) else "J = inf (out of reach)"]
        if np.isfinite(Jp[k]) and np.isfinite(Jm[k]) and int(codes[k]) != 0 and STOP_REASONS[int(codes[k])] == "dead end":
            ctx += [f"J+ = {Jp[k]:.3f}", f"J- = {Jm[k]:.3f}"]
        if J_th is not None:
            ctx.append(f"J_th = {J_th:g}")
        ctx.append(f"q7 = {q7[k]:+.3f} m")
        out.append((k, 2, t[k], "ERROR", f"stop: {STOP_REASONS[int(codes[k])]} at {t[k]:.2f} s ({', '.join(ctx)})"))
    out.sort(key=lambda e: (e[0], e[1]))
    return [(float(tt), level, text) for _, _, tt, level, text in out]


FK_BLOCK = 1024


@functools.cache
def _joint_points_fn():
    import jax


    return jax.jit(jax.vmap(joint_points, in_axes=(0, 0, None)))


def _joint_points(
    q: Float[np.ndarray, "T 6"], q7: Float[np.ndarray, "T"], arm: ArmParams
) -> Float[np.ndarray, "T 5 3"]:
    # Padded to a whole number of FK_BLOCK rows: one compiled FK serves every run length.
    n = len(q7)
    size = max(1, math.ceil(n / FK_BLOCK)) * FK_BLOCK
    qp = np.zeros((size, 6), q.dtype)
    q7p = np.zeros(size, qp.dtype)
    qp[:n], q7p[:n] = q, q7
    return np.asarray(_joint_points_fn()(qp, q7p, arm), np.float64)[:n]


def _metric(m: dict, key: str, default=math.nan):
    return m.get(key, default)


def _info_markdown(run: Run, label: str, J_th: float, method: str | None, ev, end: int, arm: ArmParams | None,
                   limits: Mapping | None) -> str:
    m = run.summary()
    reason = STOP_REASONS[int(m["stop_reason"])]
    levels = " · ".join(f"{lv}: **{'yes' if m.get(lv) else 'no'}**" for lv in LEVELS if lv in m)
    rows = [
        ("method", method or "?"), ("stop reason", reason),
        ("stop time, s", f"{m['stop_time']:.2f}"), ("progress", f"{m['progress']:.3f}"),
        ("path time, s", f"{_metric(m, 'path_time'):.2f}"),
        ("jumps q1..q6", m["jumps"]), ("limit entries q1..q7", m["limit_entries"]),
        ("reversals per s, q1..q6", " ".join(f"{v:.1f}" for v in np.ravel(_metric(m, "reversal_rate", [])))),
        ("peak joint speed, rad/s, q1..q6", " ".join(f"{v:.2f}" for v in np.ravel(m["max_qdot"]))),
        ("peak base speed, m/s", f"{_metric(m, 'max_q7dot'):.3f}"),
        ("base switches per s", f"{_metric(m, 'base_switch_rate'):.2f}"),
        ("base travel, m", f"{m['base_travel']:.3f}"), ("max |q7|, m", f"{m['max_abs_q7']:.3f}"),
        ("contour error max, m", f"{m['contour_max']:.4g}"), ("contour error RMS, m", f"{m['contour_rms']:.4g}"),
        ("J_th", f"{J_th:g}"),
    ]
    for k, v in (limits or {}).items():
        rows.append((k, v))
    body = "\n".join(f"| {k} | {v} |" for k, v in rows)
    t_end = float(np.asarray(run.t)[end - 1])
    ev_lines = "\n".join(f"- {text}" for _, _, text in ev[:EVENTS_IN_INFO]) or "- none"
    if len(ev) > EVENTS_IN_INFO:
        ev_lines += f"\n- … {len(ev) - EVENTS_IN_INFO} more in the events log"
    return (f"# {label or 'run'}\n\n{levels}\n\n| metric | value |\n|---|---|\n{body}\n\n"
            f"## Events\n\n{ev_lines}\n\n"
            f"## Plot key\n\n{PLOT_KEY}\n\nSignals are logged up to {t_end:.2f} s: {HOLD_S:g} s after the run "
            f"stopped or its path ended; the 3D scene at {SCENE_HZ:g} Hz.\n")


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


def logged_steps(run: Run) -> int:
    """How many steps of ``run`` are logged: up to :data:`HOLD_S` after the step where it
    stopped or its path ended (the rest repeats the last state: the program holds, the
    tool stands at the path's end), at least 2."""
    t = np.asarray(run.t, np.float64)
    T = t.shape[0]
    dt = t[1] - t[0] if T > 1 else 1.0
    m = run.metrics
    stop = int(np.asarray(m.stop_step))
    last = stop if stop >= 0 else int(round(float(np.asarray(getattr(m, "path_time", t[-1]))) / dt))
    return int(min(T, max(2, last + 1 + int(round(HOLD_S / dt)))))


def _scene_index(end: int, dt: float) -> np.ndarray:
    stride = max(1, int(round(1.0 / (SCENE_HZ * dt))))
    return np.unique(np.concatenate([np.arange(0, end, stride), [end - 1]]))


def _series(rec: rr.RecordingStream, entity: str, index: rr.TimeColumn, values, names, colors, widths=None) -> None:
    """One entity, one shared time column, one line per column of ``values`` (T, n)."""
    values = np.asarray(values, np.float64).reshape(len(values), -1)
    # The viewer cannot draw +-inf (an unreachable pose has J = +inf): show a gap instead.
    values = np.where(np.isfinite(values), values, np.nan)
    rec.log(entity, rr.SeriesLines(names=list(names), colors=list(colors), widths=widths), static=True)
    rec.send_columns(entity, indexes=[index], columns=rr.Scalars.columns(scalars=values))


def generator_signals(run: Run, method: str | None) -> dict[str, tuple[str, np.ndarray]]:
    """The method's decision signals of ``run``, by entity name: ``(series name, values)``.

    The relay's probes ``J+``, ``J−`` and its ``direction`` (−1, 0, +1); the gradient
    resolver's ``Φ`` and ``∂Φ/∂q7``, which it reports in the ``J_plus``/``J_minus`` slots
    (:mod:`jaxik.methods._gradient`); nothing for a method whose slots are NaN throughout (the
    fixed base, a replayed plan).
    """
    Jp, Jm = np.asarray(run.J_plus, np.float64), np.asarray(run.J_minus, np.float64)
    d = np.asarray(run.direction, np.float64)
    if not (np.isfinite(Jp).any() or np.isfinite(Jm).any()):
        return {}
    if method == "gradient":
        return {"phi": ("Φ (soft max of J)", Jp), "dphi_dq7": ("∂Φ/∂q7, 1/m", Jm), "direction": ("direction", d)}
    return {"J_plus": ("J+ (probe at q7 + Δq7)", Jp), "J_minus": ("J− (probe at q7 − Δq7)", Jm),
            "direction": ("direction (−1, 0, +1)", d)}


def log_run(
    rec: rr.RecordingStream,
    prefix: str,
    run: Run,
    traj: Trajectory,
    arm: ArmParams | None = None,
    J_th: float = GeneratorParams.J_th,  # the declared default (jaxik.core._params)
    label: str = "",
    method: str | None = None,
    limits: Mapping | None = None,
) -> list[tuple[float, str, str]]:
    """Log one simulated run (:func:`jaxik.simulate`) under ``prefix`` on the ``time`` timeline.

    Signals are logged up to :func:`logged_steps`; the 3D scene at :data:`SCENE_HZ`.

    Args:
        rec: the recording stream.
        prefix: entity-path prefix of this run, e.g. ``"runs/seed/relay"``.
        run: one run (no batch axis), T steps.
        traj: the trajectory it followed (its ``r`` is the desired path).
        arm: the arm the run used (seed defaults when omitted).
        J_th: the generator's threshold, drawn as a line with the indicators.
        label: a human-readable title for the run's info document.
        method: the run's method name (``Settings.method``): names its decision signals.
        limits: extra ``{name: value}`` rows for the info document (e.g. the drive limits).

    Returns:
        The events logged to ``prefix/events`` (see :func:`events`).
    """
    arm = ArmParams() if arm is None else arm
    _check_run(run, traj)
    end = logged_steps(run)
    t = np.asarray(run.t, np.float64)[:end]
    dt = t[1] - t[0]
    r_des = np.asarray(traj.r, np.float64)
    p = prefix.strip("/")
    idx = _time(t)
    q = np.asarray(run.q, np.float64)[:end]
    q7 = np.asarray(run.q7, np.float64)[:end]
    q_act = np.asarray(run.q_act, np.float64)[:end]
    r_act = np.asarray(run.r_act, np.float64)
    emitted = np.asarray(run.emitted, bool)

    # 3D scene, decimated to SCENE_HZ (the plots keep every step).
    scene = _path(p, "scene")
    rec.log(scene, rr.ViewCoordinates.RIGHT_HAND_Z_DOWN, static=True)
    ks = _scene_index(end, dt)
    pts = _joint_points(np.asarray(run.q, np.float64)[ks], np.asarray(run.q7, np.float64)[ks], arm)
    ok = np.all(np.isfinite(pts), axis=(1, 2))  # NaN before anything was emitted
    if ok.any():
        tk = _time(t[ks][ok])
        rec.log(_path(scene, "arm/program"), rr.LineStrips3D.from_fields(colors=[(255, 140, 0)], radii=[0.02]),
                static=True)
        rec.send_columns(_path(scene, "arm/program"), indexes=[tk], columns=rr.LineStrips3D.columns(strips=pts[ok]))
        rec.log(_path(scene, "arm/joints"), rr.Points3D.from_fields(radii=[0.035], colors=[(60, 60, 60)]),
                static=True)
        rec.send_columns(_path(scene, "arm/joints"), indexes=[tk],
                         columns=rr.Points3D.columns(positions=pts[ok].reshape(-1, 3)).partition(np.full(ok.sum(), 5)))
    seen = (np.cumsum(emitted) > 0)[:end][ks]  # the drives start on the first program
    if seen.any():
        qa = np.asarray(run.q_act, np.float64)
        act = _joint_points(qa[ks][:, :6], qa[ks][:, 6], arm)[seen]
        rec.log(_path(scene, "arm/drive"), rr.LineStrips3D.from_fields(colors=[(150, 150, 150, 160)], radii=[0.01]),
                static=True)
        rec.send_columns(_path(scene, "arm/drive"), indexes=[_time(t[ks][seen])],
                         columns=rr.LineStrips3D.columns(strips=act))
    base = np.stack([q7[ks], np.zeros(ks.size), np.full(ks.size, -VEHICLE_HALF_SIZE[2])], axis=1)
    good = np.isfinite(q7[ks])
    rec.log(_path(scene, "vehicle"), rr.Boxes3D.from_fields(half_sizes=[VEHICLE_HALF_SIZE], colors=[(70, 110, 160)],
                                                            labels=["vehicle"], show_labels=False), static=True)
    rec.send_columns(_path(scene, "vehicle"), indexes=[_time(t[ks][good])],
                     columns=rr.Boxes3D.columns(centers=base[good]))
    rec.log(_path(scene, "path/desired"), rr.LineStrips3D([r_des], colors=[DESIRED_COLOR], radii=[0.005],
                                                          labels=["desired path r*"], show_labels=True), static=True)
    if emitted.any():
        rec.log(_path(scene, "path/drawn"), rr.LineStrips3D([r_act[emitted]], colors=[DRAWN_COLOR], radii=[0.005],
                                                            labels=["drawn path (drives)"], show_labels=True),
                static=True)
    rec.log(_path(scene, "path/target"), rr.Points3D.from_fields(colors=[DESIRED_COLOR], radii=[0.02]), static=True)
    rec.send_columns(_path(scene, "path/target"), indexes=[_time(t[ks])], columns=rr.Points3D.columns(positions=r_des[ks]))
    if seen.any():
        rec.log(_path(scene, "path/tool"), rr.Points3D.from_fields(colors=[(214, 39, 40)], radii=[0.025]), static=True)
        rec.send_columns(_path(scene, "path/tool"), indexes=[_time(t[ks][seen])],
                         columns=rr.Points3D.columns(positions=r_act[:end][ks][seen]))

    # Signals: one entity per plot, all its lines sharing one time column.
    J = np.asarray(run.J, np.float64)[:end]
    J_total = np.asarray(run.J_total, np.float64)[:end]
    _series(rec, _path(p, "q"), idx, np.concatenate([q, q7[:, None]], axis=1),
            [f"{n} (rad)" for n in JOINT_NAMES[:6]] + ["q7 (m)"], _JOINT_COLORS)
    _series(rec, _path(p, "J/indicators"), idx, np.concatenate([J, J_total[:, None]], axis=1),
            [*INDICATOR_NAMES, "J = max of the enabled"], [*_JOINT_COLORS[:6], (0, 0, 0)], [1.0] * 6 + [2.0])
    # A constant: two points draw the whole line.
    _series(rec, _path(p, "J/J_th"), _time(t[[0, -1]]), np.full(2, float(J_th)), ["J_th"], [(128, 128, 128)], [2.0])
    _series(rec, _path(p, "base"), idx, np.stack([q7, q_act[:, 6]], axis=1), ["q7 program (m)", "q7 drive (m)"],
            [_JOINT_COLORS[6], (150, 150, 150)])
    _series(rec, _path(p, "errors"), idx,
            np.stack([np.asarray(run.contour_error)[:end], np.asarray(run.orientation_error)[:end]], axis=1),
            ["contour error (m)", "orientation error (rad)"], [(214, 39, 40), (148, 103, 189)])
    for i, (name, (title, values)) in enumerate(generator_signals(run, method).items()):
        _series(rec, _path(p, "generator", name), idx, values[:end], [title], [_GEN_COLORS[i]])

    ev = events(run, float(J_th))
    if ev:
        rec.send_columns(
            _path(p, "events"), indexes=[_time([e[0] for e in ev])],
            columns=rr.TextLog.columns(text=[e[2] for e in ev], level=[e[1] for e in ev]),
        )
    info = rr.TextDocument(_info_markdown(run, label, float(J_th), method, ev, end, arm, limits),
                           media_type=rr.MediaType.MARKDOWN)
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


def level_rates(summary, runs=None):
    """Per summary row, each success level of :data:`jaxik.engine._metrics.LEVELS`:
    ``{level}_rate``, ``{level}_lo``, ``{level}_hi`` (95 % Wilson) and ``n``.

    Taken from the summary where it has them (:func:`jaxik.stats.summarize`), else counted
    from the runs table's level columns per (family, setting) with the same
    :func:`jaxik.stats._stats.wilson` interval; a level in neither is left out.
    """
    import pandas as pd


    out = pd.DataFrame(index=summary.index)
    keys = [c for c in ("family", "setting") if c in summary]
    n = summary["n"].to_numpy(np.float64) if "n" in summary else None
    grouped = None
    if runs is not None and len(runs) and keys and all(k in runs for k in keys):
        grouped = runs.groupby(keys, sort=False)
    for lv in LEVELS:
        if all(f"{lv}_{x}" in summary for x in ("rate", "lo", "hi")):
            for x in ("rate", "lo", "hi"):
                out[f"{lv}_{x}"] = summary[f"{lv}_{x}"].to_numpy(np.float64)
        elif grouped is not None and lv in runs:
            agg = grouped[lv].agg(["sum", "count"])
            idx = pd.MultiIndex.from_frame(summary[keys]) if len(keys) > 1 else summary[keys[0]]
            agg = agg.reindex(idx)
            k, cnt = agg["sum"].to_numpy(np.float64), agg["count"].to_numpy(np.float64)
            lo, hi = wilson(k, cnt)
            out[f"{lv}_rate"], out[f"{lv}_lo"], out[f"{lv}_hi"] = k / np.maximum(cnt, 1), lo, hi
            n = cnt if n is None else n
    out["n"] = n if n is not None else np.nan
    return out.reset_index(drop=True)


def _row_names(summary) -> list[str]:
    """Short names of the summary rows for axis notes: ``"3 relay grid"`` (``"/family"`` when several)."""
    idx = _setting_index(summary)
    lab = summary["label"].astype(str).tolist() if "label" in summary else [""] * len(summary)
    if not any(lab) and "method" in summary:
        lab = summary["method"].astype(str).tolist()
    fam = summary["family"].astype(str).tolist() if "family" in summary else [""] * len(summary)
    several = len(set(fam)) > 1
    return [f"{k} {l}".strip() + (f" /{f}" if several else "") for k, l, f in zip(idx, lab, fam)]


def axis_note(summary) -> str:
    """What the bars' x positions are: ``"x = setting: 0 fixed base · 1 seed's relay · 2–5 relay grid"``
    (runs of rows with one label are merged)."""
    idx = _setting_index(summary)
    lab = summary["label"].astype(str).tolist() if "label" in summary else [""] * len(summary)
    fam = summary["family"].astype(str).tolist() if "family" in summary else [""] * len(summary)
    several = len(set(fam)) > 1
    parts: list[tuple[int, int, str]] = []
    for pos, (k, l, f) in enumerate(zip(idx, lab, fam)):
        name = (l or "") + (f" /{f}" if several else "")
        if parts and parts[-1][2] == name and idx[parts[-1][1]] + 1 == k:
            parts[-1] = (parts[-1][0], pos, name)
        else:
            parts.append((pos, pos, name))
    text = " · ".join(f"{idx[a]}{'' if a == b else f'–{idx[b]}'} {n}".strip() for a, b, n in parts)
    pos = "" if np.array_equal(idx, np.arange(len(idx))) else " (bars at row positions 0..n−1)"
    return f"x = setting{pos}: {text}"


def _settings_table(summary, labels: list[str], levels) -> str:
    lv = [x for x in LEVELS if f"{x}_rate" in levels]
    head = "| row | setting | n | " + " | ".join(f"{x} rate (95 % CI)" for x in lv) + " | description |"
    lines = ["# Settings and success levels", "",
             "Rates over the n runs of each setting (family), with 95 % Wilson intervals; "
             "the levels nest: drivable ⊂ smooth ⊂ clean ⊂ completed (docs/method.md).", "",
             head, "|" + "---|" * (4 + len(lv))]
    for pos, (k, (_, row), lab) in enumerate(zip(_setting_index(summary), levels.iterrows(), labels)):
        n = int(row["n"]) if np.isfinite(row["n"]) else ""
        cells = [f"{row[f'{x}_rate']:.3f} [{row[f'{x}_lo']:.3f}, {row[f'{x}_hi']:.3f}]" for x in lv]
        lines.append(f"| {pos} | {k} | {n} | {' | '.join(cells)} | {lab.split(':', 1)[1].strip()} |")
    return "\n".join(lines) + "\n"


def _histogram(x: np.ndarray, integer: bool) -> np.ndarray:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return np.array([0.0, 1.0])
    if integer and x.max() - x.min() < HIST_BINS:
        return np.arange(np.floor(x.min()), np.ceil(x.max()) + 2) - 0.5
    return np.histogram_bin_edges(x, bins=HIST_BINS)


def log_overview(rec: rr.RecordingStream, summary=None, runs=None) -> None:
    """Log the sweep overview: static bar charts by setting (visible on any timeline),
    the same aggregates over the ``setting`` timeline, and histograms.

    Args:
        rec: the recording stream.
        summary: the per-setting table of :func:`jaxik.stats._stats.summarize` (or None).
        runs: the runs table (one row per trajectory × setting; or None), for the
            success levels missing from the summary and the histograms of
            ``base_travel``, ``contour_max`` and ``jumps`` (each method's share of its runs).
    """
    if summary is not None and len(summary):
        idx = rr.TimeColumn(SETTING_TIMELINE, sequence=_setting_index(summary))
        pos = np.arange(len(summary), dtype=np.float64)

        def series(entity, values, name, color=None, width=None):
            values = np.asarray(values, np.float64)
            values = np.where(np.isfinite(values), values, np.nan)
            rec.log(entity, rr.SeriesLines(names=name, colors=color, widths=width), static=True)
            rec.log(entity, rr.SeriesPoints(names=name, colors=color, marker_sizes=3.0), static=True)
            rec.send_columns(entity, indexes=[idx], columns=rr.Scalars.columns(scalars=values))

        levels = level_rates(summary, runs)
        for lv in LEVELS:
            if f"{lv}_rate" not in levels:
                continue
            rec.log(_path("overview/levels", lv),
                    rr.BarChart(levels[f"{lv}_rate"].to_numpy(np.float64), abscissa=pos,
                                color=_LEVEL_COLORS[lv]), static=True)
        for i, name in enumerate(RATES.values()):
            if f"{name}_rate" not in summary:
                continue
            color = _JOINT_COLORS[i % len(_JOINT_COLORS)]
            series(_path("overview/rates", name), summary[f"{name}_rate"], f"{name} rate", color, 2.0)
            for bound in ("lo", "hi"):
                if f"{name}_{bound}" in summary:
                    series(_path("overview/rates", name, bound), summary[f"{name}_{bound}"], f"{name} {bound}",
                           color, 0.5)
            # Static copy per setting: visible whatever timeline the time panel shows.
            rec.log(_path("overview/by_setting", name),
                    rr.BarChart(summary[f"{name}_rate"].to_numpy(np.float64), abscissa=pos, color=color), static=True)
        for m in REALS:
            for st in REAL_STATS:
                if f"{m}_{st}" in summary:
                    series(_path("overview", m, st), summary[f"{m}_{st}"], f"{m} {st}")
        if "n" in summary:
            series("overview/n", summary["n"], "trajectories")
        labels = setting_labels(summary)
        rec.send_columns("overview/settings", indexes=[idx],
                         columns=rr.TextLog.columns(text=labels, level=["INFO"] * len(labels)))
        rec.log("overview/settings_table", rr.TextDocument(_settings_table(summary, labels, levels),
                                                           media_type=rr.MediaType.MARKDOWN), static=True)

    if runs is not None and len(runs):
        groups = (list(runs.groupby("method", sort=True)) if "method" in runs else [("all", runs)])
        for h in HISTOGRAMS:
            if h not in runs:
                continue
            x_all = runs[h].to_numpy(np.float64)
            edges = _histogram(x_all, integer=h == "jumps")
            centres, widths = (edges[1:] + edges[:-1]) / 2, np.diff(edges)
            doc = [f"# {h}", "", "Each method's share of its own runs per bin (methods differ in run counts).", "",
                   f"bin edges: {', '.join(f'{e:.4g}' for e in edges)}", "",
                   "| method | n | counts |", "|---|---|---|"]
            for method, g in groups:
                x = g[h].to_numpy(np.float64)
                counts, _ = np.histogram(x[np.isfinite(x)], bins=edges)
                share = counts / max(len(x), 1)
                rec.log(_path("overview/hist", h, str(method)),
                        rr.BarChart(share, abscissa=centres, widths=widths,
                                    color=_METHOD_COLORS.get(str(method), (127, 127, 127))), static=True)
                doc.append(f"| {method} | {len(x)} | {' '.join(str(int(c)) for c in counts)} |")
            rec.log(_path("overview/hist", h, "bins"),
                    rr.TextDocument("\n".join(doc) + "\n", media_type=rr.MediaType.MARKDOWN), static=True)


def log_findings(rec: rr.RecordingStream, markdown: str) -> None:
    """Log the report's findings as a markdown document at ``findings``."""
    rec.log("findings", rr.TextDocument(markdown, media_type=rr.MediaType.MARKDOWN), static=True)


# --------------------------------------------------------------------------- layout
NO_LEGEND = rrb.PlotLegend(visible=False)
_TEXT_LOG_COLUMNS = rrb.TextLogColumns(
    timeline_columns=[rrb.components.TimelineColumn(TIMELINE, visible=True)],
    text_log_columns=[rrb.components.TextLogColumn(k, visible=v) for k, v in (
        ("loglevel", True), ("body", True), ("entitypath", False))],
)


def _run_views(p: str, name: str, compact: bool = False, generator: bool = True) -> list:
    p = p.strip("/")
    scene = rrb.Spatial3DView(origin=f"/{p}/scene", name=f"{name}: 3D (blue: desired r*, green: drawn)")
    q = rrb.TimeSeriesView(origin=f"/{p}/q", name=f"{name}: q1..q7", plot_legend=NO_LEGEND)
    J = rrb.TimeSeriesView(origin=f"/{p}/J", name=f"{name}: J1..J6, J, J_th", plot_legend=NO_LEGEND)
    if compact:
        return [scene, q, J]
    base = rrb.TimeSeriesView(origin=f"/{p}", contents=[f"+ /{p}/base/**", f"+ /{p}/errors/**"],
                              name=f"{name}: q7, errors", plot_legend=NO_LEGEND)
    gen = rrb.TimeSeriesView(origin=f"/{p}/generator", name=f"{name}: generator's decision signals",
                             plot_legend=NO_LEGEND)
    log = rrb.TextLogView(origin=f"/{p}/events", name=f"{name}: events (jump / limit / stop)",
                          columns=_TEXT_LOG_COLUMNS)
    info = rrb.TextDocumentView(origin=f"/{p}/info", name=f"{name}: summary, events, plot key")
    return [scene, q, J, base, gen if generator else None, log, info]


def blueprint(
    run_prefixes: Sequence[str] = (),
    *,
    names: Mapping[str, str] | None = None,
    pairs: Sequence[tuple] = (),
    overview: bool = True,
    findings: bool = True,
    axis: str = "",
    generators: Sequence[str] | None = None,
) -> rrb.Blueprint:
    """The layout: findings first, the overview, side-by-side pairs, one tab per run.

    The time panel shows the ``time`` timeline when runs are logged (their plots), else
    ``setting``; the overview's first views are static bar charts, which have data on
    either, and its ``setting``-timeline plots are in a later tab named so.

    Args:
        run_prefixes: prefixes of the runs logged with :func:`log_run`.
        names: optional tab titles by prefix (default: the prefix).
        pairs: ``(prefix_a, prefix_b)`` or ``(prefix_a, prefix_b, title)``, shown side by
            side (3D, q1..q7, indicators), e.g. the seed's scenario with the fixed base
            and with the relay generator: its figs. 6 and 8.
        overview: include the sweep overview tab.
        findings: include the findings tab.
        axis: what the bar charts' x positions are (:func:`axis_note`), in their titles.
        generators: the prefixes whose runs have decision signals (default: all).
    """
    names = dict(names or {})
    title = lambda p: names.get(p, p.strip("/"))  # noqa: E731
    gens = set(run_prefixes if generators is None else (g.strip("/") for g in generators))
    note = f" — {axis}" if axis else ""
    tabs: list = []
    if findings:
        tabs.append(rrb.TextDocumentView(origin="/findings", name="findings"))
    if overview:
        levels = [rrb.BarChartView(origin=f"/overview/levels/{lv}", name=f"{lv} rate by setting{note}",
                                   plot_legend=NO_LEGEND) for lv in LEVELS]
        table = rrb.TextDocumentView(origin="/overview/settings_table", name="settings, level rates with 95 % CI")
        by_setting = [rrb.BarChartView(origin=f"/overview/by_setting/{r}", name=f"{r} rate by setting{note}",
                                       plot_legend=NO_LEGEND) for r in RATES.values()]
        rates = rrb.TimeSeriesView(origin="/overview/rates", name="rates over the 'setting' timeline",
                                   contents=[f"+ /overview/rates/{r}" for r in RATES.values()], plot_legend=NO_LEGEND)
        clean = rrb.TimeSeriesView(origin="/overview/rates/clean", name="clean rate, 95 % CI", plot_legend=NO_LEGEND)
        reals = [rrb.TimeSeriesView(origin=f"/overview/{m}", name=m, plot_legend=NO_LEGEND) for m in REALS]
        hists = [rrb.BarChartView(origin=f"/overview/hist/{h}", name=f"histogram: {h} (share of each method's runs)",
                                  contents=[f"+ /overview/hist/{h}/**", f"- /overview/hist/{h}/bins"],
                                  plot_legend=rrb.PlotLegend(rrb.Corner2D.RightTop)) for h in HISTOGRAMS]
        bins = [rrb.TextDocumentView(origin=f"/overview/hist/{h}/bins", name=f"bins: {h}") for h in HISTOGRAMS]
        tabs.append(rrb.Tabs(
            rrb.Vertical(rrb.Grid(*levels, grid_columns=2), table, row_shares=[3, 2], name="success levels"),
            rrb.Grid(*by_setting, grid_columns=3, name="rates by setting"),
            rrb.Vertical(rrb.Horizontal(*hists), rrb.Horizontal(*bins), row_shares=[3, 1], name="distributions"),
            rrb.Vertical(rrb.Horizontal(rates, clean, column_shares=[2, 1]), rrb.Grid(*reals, grid_columns=3),
                         row_shares=[1, 2], name="on the 'setting' timeline (select it in the time panel)"),
            rrb.TextLogView(origin="/overview/settings", name="settings log"),
            name="overview", active_tab=0,
        ))
    for pair in pairs:
        a, b = pair[0], pair[1]
        name = pair[2] if len(pair) > 2 else f"{title(a)} vs {title(b)}"
        tabs.append(rrb.Horizontal(rrb.Vertical(*_run_views(a, title(a), compact=True), row_shares=[2, 1, 1]),
                                   rrb.Vertical(*_run_views(b, title(b), compact=True), row_shares=[2, 1, 1]),
                                   name=name))
    for p in run_prefixes:
        scene, q, J, base, gen, log, info = _run_views(p, title(p), generator=p.strip("/") in gens)
        tabs.append(rrb.Horizontal(
            rrb.Vertical(scene, log, info, row_shares=[3, 1, 2]),
            rrb.Vertical(*[v for v in (q, J, base, gen) if v is not None]),
            column_shares=[1, 1], name=title(p),
        ))
    timeline = TIMELINE if run_prefixes else SETTING_TIMELINE
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=0 if tabs else None), rrb.TimePanel(timeline=timeline),
                         collapse_panels=False)


# --------------------------------------------------------------------------- the file
_RUN_KEYS = ("prefix", "run", "traj", "arm", "J_th", "label", "method", "limits")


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
    spec.setdefault("method", None)
    spec.setdefault("limits", None)
    unknown = set(spec) - set(_RUN_KEYS)
    if unknown:
        raise ValueError(f"a trajectory entry has unknown keys {sorted(unknown)}; known: {list(_RUN_KEYS)}")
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
        trajectories: entries ``(prefix, run, traj, arm, J_th, label, method, limits)`` as
            tuples (all after ``traj`` optional) or dicts with those keys, each logged with
            :func:`log_run`.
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
        axis=axis_note(summary) if summary is not None and len(summary) else "",
        generators=[s["prefix"] for s in specs if generator_signals(s["run"], s["method"])],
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
            log_run(rec, s["prefix"], s["run"], s["traj"], s["arm"], s["J_th"], s["label"], s["method"], s["limits"])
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


def regret_entries(rows, relay, oracle_settings, replay):
    """``(trajectories, pairs)`` for :func:`write_recording`: each regret path with the
    oracle's plan (``simulate`` of an ``oracle`` setting replays it through the shared
    step) beside the relay's motion. ``replay(family, trajectory, settings) -> (Trajectory, Run)``."""
    trajs, pairs = [], []
    for rank, row in enumerate(rows.itertuples()):
        base = f"regret/{rank + 1}-{row.family}-{row.trajectory}"
        for name, st in (("oracle", oracle_settings), ("relay", relay)):
            traj, run = replay(row.family, int(row.trajectory), st)
            label = f"{row.family} #{row.trajectory} ({name}), regret rank {rank + 1}, J* = {row.J_star:.3f}"
            trajs.append((f"{base}/{name}", run, traj, st.arm, float(np.asarray(st.gen.J_th)), label))
        pairs.append((f"{base}/oracle", f"{base}/relay",
                      f"regret {rank + 1}: {row.family} #{row.trajectory}, feasible (J* = {row.J_star:.3f}), relay not clean"))
    return trajs, pairs
