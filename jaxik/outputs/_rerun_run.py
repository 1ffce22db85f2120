"""Logging one run into a Rerun recording: its events, the 3D scene (the joint points'
FK), the signals and the method's decision signals (:func:`log_run`).

Everything is sent column-wise (``send_columns`` with a ``TimeColumn``), one call per
entity; the lines of one plot share one entity (a multi-instance ``Scalars``) and so one
time column. What keeps a run small: its signals end :data:`HOLD_S` after it stops or
its path ends (:func:`logged_steps`), its 3D scene is sampled at :data:`SCENE_HZ`,
constants are two points.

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
  ``direction``; the preview's ``J_hold``, ``J_plus``, ``J_minus`` (predicted peaks over its
  window), ``direction``;
- ``P/events`` — text log: jumps, limit entries, the stop (see :func:`events`);
- ``P/info`` — markdown: the run's levels and metrics, its events, the plot key.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping

import jax
import numpy as np
import rerun as rr
from jaxtyping import Float

from jaxik.core._kinematics import joint_points
from jaxik.core._params import ArmParams, GeneratorParams
from jaxik.core._program import STOP_REASONS
from jaxik.core._schema import INDICATOR_NAMES
from jaxik.core._trajectory import Trajectory
from jaxik.engine._metrics import LEVELS
from jaxik.engine._simulate import Run
from jaxik.outputs._rerun_shared import _JOINT_COLORS, TIMELINE, _path

JOINT_NAMES = tuple(f"q{i}" for i in range(1, 8))

# Vehicle body drawn above the base point O' (z is down, so "above" is -z).
VEHICLE_HALF_SIZE = (0.3, 0.2, 0.08)

_GEN_COLORS = [(31, 119, 180), (255, 127, 14), (0, 0, 0), (44, 160, 44)]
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


def _time(t) -> rr.TimeColumn:
    # Round to whole nanoseconds ourselves: rerun truncates seconds * 1e9, which turns
    # float32 times like 0.02 into 19999999 ns.
    ns = np.round(np.asarray(t, np.float64) * 1e9).astype(np.int64)
    return rr.TimeColumn(TIMELINE, duration=ns.astype("timedelta64[ns]"))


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
    (:mod:`jaxik.methods._gradient`); the preview's predicted peak J of holding, moving + and
    moving − over its window (:mod:`jaxik.methods._preview`); nothing for a method whose slots
    are NaN throughout (the fixed base, a replayed plan).
    """
    Jp, Jm = np.asarray(run.J_plus, np.float64), np.asarray(run.J_minus, np.float64)
    d = np.asarray(run.direction, np.float64)
    if method == "preview":  # jaxik.methods._preview: +inf (a move that cannot stay clean) shows as a gap
        return {"J_hold": ("predicted peak J holding, over the window", np.asarray(run.J_hold, np.float64)),
                "J_plus": ("predicted peak J moving +", Jp), "J_minus": ("predicted peak J moving −", Jm),
                "direction": ("direction (−1, 0, +1)", d)}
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
