"""The seed's scenario in a report: the fixed base and the relay on ``jaxik.paper_path()``
(the seed's figs. 6 and 8), as given by the caller or re-simulated from the sweep.

Events are read from the histories of :class:`jaxik.Run` (its ``jump`` and ``violation``
flags are the same update the metrics count, :mod:`jaxik.engine._metrics`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from jaxik.table import JOINTS6, JOINTS7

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
        **_motion(m),
    }


def _motion(m: dict) -> dict:
    """The levels and what they judge, from ``Run.summary()`` (absent keys: an older Run)."""
    out = {}
    for k in ("smooth", "drivable"):
        if k in m:
            out[k] = bool(m[k])
    if "reversal_rate" in m and "reversals" in m:
        rate = np.asarray(m["reversal_rate"], float)
        i = int(np.argmax(rate))
        out["reversal_rate_max"] = float(rate[i])
        out["reversal_rate_min"] = float(rate.min())
        out["reversal_joint"] = JOINTS6[i]
        out["reversals_joint"] = int(np.asarray(m["reversals"])[i])
    if "max_qdot" in m:
        qd = np.asarray(m["max_qdot"], float)
        i = int(np.argmax(qd))
        out["peak_qdot"], out["peak_qdot_joint"] = float(qd[i]), JOINTS6[i]
    if "base_switches" in m:
        out["base_switches"] = int(m["base_switches"])
        out["base_switch_rate"] = float(m.get("base_switch_rate", float("nan")))
    return out


def describe(name: str, ev: dict) -> str:
    """One short bullet on a run of the seed's scenario (the figure beside it has the detail)."""
    if ev["completed"]:
        text = f"{name}: reaches the end of the path ({ev['duration']:.2f} s)"
    else:
        text = (f"{name}: stops at {ev['stop_time']:.2f} s ({ev['stop_reason']}) after "
                f"{fmt_pct(ev['progress'])} % of the path")
    if ev["jumps"]:
        e = ev["jumps"][0]
        n = len(ev["jumps"])
        text += f"; {n} jump{'s' if n != 1 else ''}, the first {e['joint']} {e['dq']:+.2f} rad at {e['time']:.2f} s"
    else:
        text += "; no jump"
    if ev["violations"]:
        text += "; beyond its limit: " + ", ".join(
            f"{j} from {iv[0][0]:.2f} s" for j, iv in list(ev["violations"].items())[:2])
    if "smooth" in ev:
        lvl = "drivable" if ev.get("drivable") else "smooth" if ev["smooth"] else "clean" if ev["clean"] else \
            "completed" if ev["completed"] else "stopped"
        text += f"; level: {lvl}"
    text += f"; base travel {fmt_real(ev['base_travel'])} m."
    return text


def series(run):
    """Time, q1..q6 and q7 of the emitted program (NaN where nothing was emitted)."""
    h = _np(run)
    e = h["emitted"]
    q = np.where(e[:, None], h["q"], np.nan)
    q7 = np.where(e, h["q7"], np.nan)
    return h["t"], q, q7, h["jump"] & e[:, None]


# ---------------------------------------------------------------- re-simulation from a sweep
def sweep_meta(run_dir) -> dict:
    """The sweep's ``dt``, ``dtype`` and ``steps`` from ``meta.json`` (written by
    ``jaxik.run_sweep``), else the defaults (``steps`` None)."""
    out = {"dt": DEFAULT_DT, "dtype": "float32", "steps": None}
    try:
        data = json.loads((Path(run_dir) / "meta.json").read_text())
    except (OSError, ValueError):
        return out
    if isinstance(data, dict):
        if isinstance(data.get("dt"), (int, float)) and data["dt"] > 0:
            out["dt"] = float(data["dt"])
        if data.get("dtype") in ("float32", "float64"):
            out["dtype"] = data["dtype"]
        steps = data.get("steps")
        if isinstance(steps, int) and not isinstance(steps, bool) and 2 <= steps <= 10**7:
            out["steps"] = steps
    return out


def paper_trajectory(tool_speed: float, dt: float, dtype: str = "float32"):
    """The seed's path sampled at ``dt`` and ``tool_speed`` to its end, in ``dtype``."""
    import jax

    import jaxik

    with jax.enable_x64(dtype == "float64"):
        return jaxik.paper_path(dt=dt, dtype=dtype, speed=tool_speed)


def simulate_from_sweep(summ, run_dir):
    """Fixed and relay runs of the seed's scenario with the sweep's ``dt``, dtype and
    representative settings (:func:`jaxik.sweeps.paper_scenario`, the same as
    ``jaxik.run_sweep``'s recording). Returns ``(scenario, note)``; the scenario is
    ``((traj, fixed run, relay run), arm, J_th)``."""
    import jaxik

    meta = sweep_meta(run_dir)
    return jaxik.sweeps.paper_scenario(summ, dt=meta["dt"], dtype=meta["dtype"], steps=meta["steps"]), None
