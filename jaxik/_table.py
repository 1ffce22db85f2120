"""Flattening settings and metrics into the columns of a runs table (one row per
(trajectory, setting)). The column names here are the product's vocabulary: reports,
recordings and tests read them.

Setting columns: ``method`` ("fixed" or "relay"), ``J_th``, ``q7_dot``, ``dq7``,
``tool_speed``, ``L1``..``L4``, ``q1_max``..``q6_max``, ``q7_max``,
``omega1_max``..``omega6_max``, ``v7_max``, ``jump_speed``, ``reversal_band``,
``max_reversal_rate``, ``contour_tol``, ``J1_on``..``J6_on``.

Metric columns: ``completed``, ``clean``, ``smooth``, ``drivable``, ``stop_reason`` ("none", "dead end",
"unreachable"), ``dead_end``, ``unreachable``, ``stop_step``, ``stop_time``, ``progress``,
``n_emitted``, ``jumps`` (total) and ``jumps_q1``..``jumps_q6``, ``has_jump``,
``reversals_q1``..``q6``, ``max_qdot_q1``..``q6``, ``limit_steps_q1``..``q7``,
``violation_steps`` (total), ``has_violation``, ``limit_entries_q1``..``q7``,
``max_limit_ratio_q1``..``q7``, ``time_above_J1``..``J6``, ``max_J1``..``J6``,
``base_travel``, ``base_moving_fraction``, ``base_direction_changes``, ``max_abs_q7``,
``contour_max``, ``contour_rms``, ``orientation_max``, ``path_time``,
``reversal_rate_q1``..``q6``, ``max_q7dot``, ``base_switches``, ``base_switch_rate``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ._generator import STOP_REASONS
from ._params import Settings

JOINTS6 = [f"q{i}" for i in range(1, 7)]
JOINTS7 = [f"q{i}" for i in range(1, 8)]
INDICATORS = [f"J{i}" for i in range(1, 7)]

SETTING_COLUMNS = (
    ["method", "J_th", "q7_dot", "dq7", "tool_speed", "L1", "L2", "L3", "L4"]
    + [f"q{i}_max" for i in range(1, 8)]
    + [f"omega{i}_max" for i in range(1, 7)]
    + ["v7_max", "jump_speed", "reversal_band", "max_reversal_rate", "contour_tol"]
    + [f"{j}_on" for j in INDICATORS]
)

_PER_JOINT = {
    "jumps": JOINTS6, "reversals": JOINTS6, "reversal_rate": JOINTS6, "max_qdot": JOINTS6,
    "limit_steps": JOINTS7, "limit_entries": JOINTS7, "max_limit_ratio": JOINTS7,
}
_PER_INDICATOR = {"time_above": INDICATORS, "max_J": INDICATORS}


def settings_columns(settings: Settings) -> dict[str, np.ndarray]:
    """Columns of a batched :class:`Settings` (leading axis = setting index)."""
    a = lambda x: np.asarray(x)  # noqa: E731
    s = settings
    n = a(s.gen.J_th).reshape(-1).shape[0]
    cols: dict[str, np.ndarray] = {
        "method": np.where(a(s.gen.enabled), "relay", "fixed"),
        "J_th": a(s.gen.J_th), "q7_dot": a(s.gen.q7_dot), "dq7": a(s.gen.dq7),
        "tool_speed": a(s.tool_speed),
        "L1": a(s.arm.L1), "L2": a(s.arm.L2), "L3": a(s.arm.L3), "L4": a(s.arm.L4),
    }
    for i in range(6):
        cols[f"q{i + 1}_max"] = a(s.arm.q_max)[..., i]
    cols["q7_max"] = a(s.arm.q7_max)
    for i in range(6):
        cols[f"omega{i + 1}_max"] = a(s.drive.omega_max)[..., i]
    cols["v7_max"] = a(s.drive.v7_max)
    cols["jump_speed"] = a(s.metric.jump_speed)
    cols["reversal_band"] = a(s.metric.reversal_band)
    cols["max_reversal_rate"] = a(s.metric.max_reversal_rate)
    cols["contour_tol"] = a(s.metric.contour_tol)
    for i, j in enumerate(INDICATORS):
        cols[f"{j}_on"] = a(s.gen.indicators)[..., i]
    return {k: np.broadcast_to(v, (n,)).copy() for k, v in cols.items()}


def metrics_columns(m) -> dict[str, np.ndarray]:
    """Columns of a batched :class:`jaxik.Metrics` (leading axis = row)."""
    out: dict[str, np.ndarray] = {}
    for name, value in m._asdict().items():
        v = np.asarray(value)
        if name in _PER_JOINT:
            for i, j in enumerate(_PER_JOINT[name]):
                out[f"{name}_{j}"] = v[..., i]
        elif name in _PER_INDICATOR:
            for i, j in enumerate(_PER_INDICATOR[name]):
                out[f"{name}_{j}" if name == "time_above" else f"max_{j}"] = v[..., i]
        elif name == "stop_reason":
            out["stop_reason"] = np.asarray(STOP_REASONS, dtype=object)[v]
            out["dead_end"] = v == 1
            out["unreachable"] = v == 2
        else:
            out[name] = v
    jumps = np.asarray(m.jumps)
    viol = np.asarray(m.limit_steps)
    out["jumps"] = jumps.sum(-1)
    out["has_jump"] = out["jumps"] > 0
    out["violation_steps"] = viol.sum(-1)
    out["has_violation"] = out["violation_steps"] > 0
    return out


def runs_frame(columns: dict[str, np.ndarray]) -> pd.DataFrame:
    return pd.DataFrame({k: np.asarray(v) for k, v in columns.items()})
