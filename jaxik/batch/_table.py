"""Flattening settings and metrics into the columns of a runs table (one row per
(trajectory, setting)). The column names here are the product's vocabulary: reports,
recordings and tests read them.

Setting columns are derived from the parameter declarations (:mod:`jaxik.core._schema`,
listed in ``docs/settings.md``): ``method``, then one column per scalar setting, one per
element of a vector setting (``q1_max``..``q6_max``, ``omega1_max``..``omega6_max``),
``J1_on``..``J6_on`` for the indicator set, then each registered method's own
parameters under their plain keys (NaN on rows of other methods).
:func:`settings_columns` and :func:`settings_from_row` are the two directions.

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

import dataclasses

import numpy as np
import pandas as pd

from jaxik.core._program import STOP_REASONS
from jaxik.core._params import Settings
from jaxik.core._schema import INDICATOR_NAMES, Spec, leaves, nested, specs
from jaxik.core import _registry as _methods
from jaxik.core._schema import label

JOINTS6 = [f"q{i}" for i in range(1, 7)]
JOINTS7 = [f"q{i}" for i in range(1, 8)]
INDICATORS = list(INDICATOR_NAMES)


_PER_JOINT = {
    "jumps": JOINTS6, "reversals": JOINTS6, "reversal_rate": JOINTS6, "max_qdot": JOINTS6,
    "limit_steps": JOINTS7, "limit_entries": JOINTS7, "max_limit_ratio": JOINTS7,
}
_PER_INDICATOR = {"time_above": INDICATORS, "max_J": INDICATORS}


def _settings_specs() -> list[tuple[tuple[str, ...], Spec]]:
    # ``method`` first: it is the first thing a reader of a runs table looks for.
    found = leaves(Settings)
    return sorted(found, key=lambda ps: ps[1].kind != "method")


# The columns of the settings every method shares (a method's own parameters follow,
# see :func:`setting_columns`).
SETTING_COLUMNS = [c for _, s in _settings_specs() for c in s.columns()]


def setting_columns() -> list[str]:
    """Every setting column: the shared ones, then each registered method's parameters."""
    out = list(SETTING_COLUMNS)
    for m in _methods.registered():
        for s in (specs(m.params) if m.params is not None else ()):
            out += [c for c in s.columns() if c not in out]
    return out


def column_label(column: str) -> str:
    """The label of a setting column in reports and recordings: ``key (unit)`` from its
    declaration (e.g. ``dq7 (m)``); other columns are their own label."""
    found = [s for _, s in _settings_specs()]
    for m in _methods.registered():
        found += specs(m.params) if m.params is not None else []
    for spec in found:
        if column in spec.columns():
            return label(spec)
    return column


def _get(obj, path):
    for p in path:
        obj = getattr(obj, p)
    return obj


def settings_columns(settings: Settings) -> dict[str, np.ndarray]:
    """Columns of a (batched or single) :class:`Settings` (leading axis = setting index)."""
    n = int(np.asarray(settings.tool_speed).reshape(-1).shape[0])
    cols: dict[str, np.ndarray] = {}
    for path, spec in _settings_specs():
        value = _get(settings, path)
        if spec.kind == "method":
            # The pre-registry fixed base (relay kernel, ``gen.enabled`` False) is a fixed row.
            en = np.asarray(settings.gen.enabled)
            cols["method"] = np.where(en, value, "fixed") if value == "relay" else np.full(n, value)
            continue
        a = np.asarray(value)
        names = spec.columns()
        if len(names) > 1:
            for i, c in enumerate(names):
                cols[c] = a[..., i]
        else:
            cols[names[0]] = a
    if settings.params is not None:
        for spec in specs(type(settings.params)):
            cols[spec.key] = np.asarray(getattr(settings.params, spec.key))
    return {k: np.broadcast_to(v, (n,)).copy() for k, v in cols.items()}


def settings_frame(settings: list[Settings]) -> pd.DataFrame:
    """The setting columns of a list of single settings (any methods), one row each;
    a method's parameter columns are NaN on the rows of other methods."""
    frames = [pd.DataFrame(settings_columns(s)) for s in settings]
    frame = pd.concat(frames, ignore_index=True)
    return frame[[c for c in setting_columns() if c in frame.columns]]


def build(cls, value_of, prefix=()):
    """An instance of a declared dataclass whose fields are ``value_of(path, spec)``
    (``dataclasses.MISSING``: keep the declared default)."""
    kw = {}
    for spec in specs(cls):
        v = value_of((*prefix, spec.key), spec)
        if v is not dataclasses.MISSING:
            kw[spec.key] = v
    for name, sub in nested(cls):
        kw[name] = build(sub, value_of, (*prefix, name))
    return cls(**kw)


def settings_from(values, method_params=None) -> Settings:
    """The :class:`Settings` of one mapping: either sweep keys (``q_max`` sets all six,
    ``indicators`` is a list of names) or runs-table columns (``q1_max``..., ``J1_on``...);
    keys that are absent keep the declared defaults."""
    def value_of(path, spec):
        if spec.kind == "method":
            return values.get("method", dataclasses.MISSING)
        if spec.kind == "indicators":
            if spec.key in values:
                names = values[spec.key]
            elif all(c in values for c in spec.columns()):
                return np.array([bool(values[c]) for c in spec.columns()])
            else:
                names = spec.default_value()
            return np.array([n in names for n in INDICATOR_NAMES])
        if spec.size:
            vec = np.full(spec.size, float(values.get(spec.key, spec.default)))
            for i, k in enumerate(spec.item_keys()):
                if k in values and not _missing(values[k]):
                    vec[i] = float(values[k])
            return vec
        if spec.key in values and not _missing(values[spec.key]):
            v = values[spec.key]
            return float(v) if spec.kind == "float" else v
        return dataclasses.MISSING

    st = build(Settings, value_of)
    m = _methods.get(st.method)
    if m.params is not None:
        st = dataclasses.replace(st, params=build(m.params, value_of))
    return st


def _missing(v) -> bool:
    return v is None or (isinstance(v, float) and np.isnan(v))


def settings_from_row(row) -> Settings:
    """The :class:`Settings` of one row of a runs table (its setting columns)."""
    return settings_from(row.to_dict() if hasattr(row, "to_dict") else dict(row))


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
