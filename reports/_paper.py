"""The seed's scenario in a report: the fixed base and the relay on ``jaxik.paper_path()``
(the seed's figs. 6 and 8), as given by the caller or re-simulated from the sweep.

Events are read from the histories of :class:`jaxik.Run` (its ``jump`` and ``violation``
flags are the same update the metrics count, :mod:`jaxik._metrics`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from jaxik._table import JOINTS6, JOINTS7

from ._analysis import fmt_pct, fmt_real

DEFAULT_DT = 0.01


def as_pair(paper_runs):
    """``(fixed, relay)`` from a pair or a ``{"fixed": ..., "relay": ...}`` mapping."""
    if paper_runs is None:
        return None
    if isinstance(paper_runs, dict):
        try:
            return paper_runs["fixed"], paper_runs["relay"]
        except KeyError:
            raise ValueError("paper_runs as a mapping needs the keys 'fixed' and 'relay'") from None
    try:
        fixed, relay = paper_runs
    except (TypeError, ValueError):
        raise ValueError("paper_runs must be a pair (fixed, relay) of jaxik.Run") from None
    for name, r in (("fixed", fixed), ("relay", relay)):
        if not hasattr(r, "q") or not hasattr(r, "metrics"):
            raise ValueError(f"paper_runs: the {name} entry is not a jaxik.Run (got {type(r).__name__})")
    return fixed, relay


def _np(run):
    return {k: np.asarray(getattr(run, k)) for k in ("t", "q", "q7", "emitted", "jump", "violation")}


def _intervals(flag: np.ndarray, t: np.ndarray):
    """Start and end times of the runs of consecutive True in ``flag``."""
    f = np.concatenate([[False], flag.astype(bool), [False]])
    d = np.diff(f.astype(np.int8))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    return [(float(t[a]), float(t[b])) for a, b in zip(starts, ends)]


def events(run) -> dict:
    """What happened in one run: its stop, its jumps (joint, size, time) and the intervals
    where a joint was at or beyond its limit."""
    h = _np(run)
    m = run.summary()
    t, q = h["t"], h["q"]
    jumps = []
    for k, i in zip(*np.nonzero(h["jump"])):
        prev = np.flatnonzero(h["emitted"][:k])
        dq = float(q[k, i] - q[prev[-1], i]) if prev.size else float("nan")
        jumps.append({"joint": JOINTS6[i], "time": float(t[k]), "dq": dq})
    jumps.sort(key=lambda e: (e["time"], e["joint"]))
    violations = {JOINTS7[i]: _intervals(h["violation"][:, i], t) for i in range(7) if h["violation"][:, i].any()}
    reasons = ("none", "dead end", "unreachable")
    return {
        "completed": bool(m["completed"]), "clean": bool(m["clean"]),
        "stop_reason": reasons[int(m["stop_reason"])], "stop_time": float(m["stop_time"]),
        "progress": float(m["progress"]), "duration": float(t[-1]),
        "jumps": jumps, "violations": violations,
        "base_travel": float(m["base_travel"]), "max_abs_q7": float(m["max_abs_q7"]),
        "contour_max": float(m["contour_max"]),
    }


def describe(name: str, ev: dict, limit: int = 8) -> str:
    """One paragraph on a run of the seed's scenario."""
    if ev["completed"]:
        text = f"{name}: reaches the end of the path ({ev['duration']:.2f} s)"
    else:
        text = (f"{name}: stops at {ev['stop_time']:.2f} s ({ev['stop_reason']}) after "
                f"{fmt_pct(ev['progress'])} % of the path")
    if ev["jumps"]:
        shown = [f"{e['joint']} {e['dq']:+.2f} rad at {e['time']:.2f} s" for e in ev["jumps"][:limit]]
        more = len(ev["jumps"]) - len(shown)
        text += f"; {len(ev['jumps'])} jump{'s' if len(ev['jumps']) != 1 else ''}: " + ", ".join(shown)
        text += f" and {more} more" if more > 0 else ""
    else:
        text += "; no jump"
    if ev["violations"]:
        parts = []
        for j, iv in ev["violations"].items():
            parts.append(f"|{j}| at or beyond its limit " + ", ".join(f"at {a:.2f} s" if b == a else f"from {a:.2f} to {b:.2f} s"
                                                                   for a, b in iv[:3])
                         + (f" (+{len(iv) - 3} more intervals)" if len(iv) > 3 else ""))
        text += "; " + "; ".join(parts)
    else:
        text += "; every joint within its limits"
    text += (f"; base travel {fmt_real(ev['base_travel'])} m (max |q7| {fmt_real(ev['max_abs_q7'])} m), "
             f"max contour error {fmt_real(ev['contour_max'])} m.")
    return text


def series(run):
    """Time, q1..q6 and q7 of the emitted program (NaN where nothing was emitted)."""
    h = _np(run)
    e = h["emitted"]
    q = np.where(e[:, None], h["q"], np.nan)
    q7 = np.where(e, h["q7"], np.nan)
    return h["t"], q, q7, h["jump"] & e[:, None]


# ---------------------------------------------------------------- re-simulation from a sweep
def settings_from_row(row):
    """The :class:`jaxik.Settings` of one row of a runs table (its setting columns)."""
    import jaxik

    arm = jaxik.ArmParams(L1=float(row["L1"]), L2=float(row["L2"]), L3=float(row["L3"]), L4=float(row["L4"]),
                          q_max=np.array([float(row[f"q{i}_max"]) for i in range(1, 7)]),
                          q7_max=float(row["q7_max"]))
    gen = jaxik.GeneratorParams(J_th=float(row["J_th"]), q7_dot=float(row["q7_dot"]), dq7=float(row["dq7"]),
                                enabled=row["method"] == "relay",
                                indicators=np.array([bool(row[f"J{i}_on"]) for i in range(1, 7)]))
    drive = jaxik.DriveParams(omega_max=np.array([float(row[f"omega{i}_max"]) for i in range(1, 7)]),
                              v7_max=float(row["v7_max"]))
    metric = jaxik.MetricParams(jump_speed=float(row["jump_speed"]), reversal_band=float(row["reversal_band"]))
    return arm, gen, drive, metric, float(row["tool_speed"])


def sweep_dt(run_dir) -> float:
    """The sweep's ``dt`` from ``meta.json`` (written by run_sweep.py), else the default."""
    meta = Path(run_dir) / "meta.json"
    try:
        data = json.loads(meta.read_text())
        for key in ("dt",):
            if key in data:
                return float(data[key])
        if isinstance(data.get("sweep"), dict) and "dt" in data["sweep"]:
            return float(data["sweep"]["dt"])
    except (OSError, ValueError, TypeError):
        pass
    return DEFAULT_DT


def paper_source():
    """jaxik's builder of the seed's path: ``jaxik.paper_path`` (or ``paper_path_spec``), else ``None``."""
    import jaxik

    for name in ("paper_path", "paper_path_spec"):
        fn = getattr(jaxik, name, None)
        if fn is not None:
            return fn
    try:
        from jaxik._paper import paper_path_spec
    except ImportError:
        return None
    return paper_path_spec


def paper_trajectory(tool_speed: float, dt: float):
    """The seed's path sampled at ``dt`` to its end, or ``None`` if jaxik has no builder of it."""
    import jax.numpy as jnp

    import jaxik

    fn = paper_source()
    if fn is None:
        return None
    try:
        p = fn()
    except TypeError:  # a builder that takes the dtype
        p = fn(jnp.zeros(()).dtype)
    if isinstance(p, jaxik.Trajectory):
        return p
    steps = int(np.ceil(float(p.total_length) / tool_speed / dt)) + 1
    return jaxik.sample(p, steps, dt, tool_speed)


def simulate_from_sweep(summ, run_dir):
    """Fixed and relay runs of the seed's scenario with the sweep's settings for it: the
    ``paper`` family's seed-setting relay (else its first relay) and its first fixed
    setting; the family's defaults (the seed's) if it has none of one method.
    Returns ``((fixed, relay), note)``; the pair is ``None`` when it cannot be built."""
    import jaxik

    from ._analysis import is_seed_setting, matched_fixed

    if paper_source() is None:
        return None, "jaxik.paper_path() is not available: the seed's scenario is not shown."
    fam = summ[summ["family"] == "paper"] if "paper" in set(summ["family"]) else summ.iloc[0:0]
    relay = fam[fam["method"] == "relay"]
    seed_rows = relay[[is_seed_setting(r) for _, r in relay.iterrows()]] if len(relay) else relay
    r_row = seed_rows.iloc[0] if len(seed_rows) else (relay.iloc[0] if len(relay) else None)
    f_row = matched_fixed(fam, r_row) if r_row is not None else None
    if f_row is None and (fam["method"] == "fixed").any():
        f_row = fam[fam["method"] == "fixed"].iloc[0]
    dt = sweep_dt(run_dir)
    runs = {}
    for method, row in (("fixed", f_row), ("relay", r_row)):
        if row is not None:
            arm, gen, drive, metric, speed = settings_from_row(row)
        else:
            arm, gen, drive, metric, speed = (jaxik.ArmParams(), jaxik.GeneratorParams(enabled=method == "relay"),
                                              jaxik.DriveParams(), jaxik.MetricParams(), 0.3)
        traj = paper_trajectory(speed, dt)
        runs[method] = jaxik.simulate(traj, arm, gen, drive, metric)
    return (runs["fixed"], runs["relay"]), None
