"""The yardstick: how many paths are achievable, and how many of those each method follows.

Per family of a runs table with oracle rows (docs/method.md, "The feasibility oracle"):

- ``feasible``: the share of paths that SOME base motion on the oracle's q7 grid follows
  cleanly; ``drive_feasible``: the share that some plan follows cleanly within the
  drives' rate limits (every ``|Δq_i|/dt <= ω_i,max`` and ``|Δq7|/dt <= v7_max``);
- per method, the **recall** at both levels: its clean rows among the ``feasible`` paths,
  and its drivable rows among the ``drive_feasible`` paths (the drivable level asks
  more than ``drive_feasible`` bounds: reversal rates and the contour error, which no
  plan-free bound checks, so a drivable recall below 100 % is not all the method's fault).

Every rate is a :class:`Rate`: count, denominator and Wilson 95 % interval. The method's
row looked at is its first setting in sweep order, or, for the relay, the seed's settings
when the sweep holds them: chosen before looking at the results, so that the figure is not
the best of N. The CLI's table (``jaxik.runs._cli``) and the report's summary and
comparison (``reports``) read this one definition.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from jaxik.methods import registered
from jaxik.stats._select import is_seed_setting
from jaxik.stats._stats import wilson

# (a method's level, the oracle's column that bounds it): recall is the first among the second.
RECALL_LEVELS = (("clean", "feasible"), ("drivable", "drive_feasible"))


@dataclass(frozen=True)
class Rate:
    """``k`` of ``n`` with its Wilson 95 % interval; ``rate`` is NaN when ``n`` is 0."""

    k: int
    n: int
    lo: float
    hi: float

    @property
    def rate(self) -> float:
        return self.k / self.n if self.n else float("nan")

    def text(self) -> str:
        """``"52.0 % [48.9, 55.1]"``; ``"– (n = 0)"`` for an empty denominator."""
        if not self.n:
            return "– (n = 0)"
        return f"{100 * self.rate:.1f} % [{100 * self.lo:.1f}, {100 * self.hi:.1f}]"


def rate(k: int, n: int) -> Rate:
    lo, hi = wilson(k, n)
    return Rate(int(k), int(n), float(lo), float(hi))


def recall(hit, among) -> Rate:
    """The share of ``among`` (a boolean mask of paths) where ``hit`` holds."""
    hit, among = np.asarray(hit, bool), np.asarray(among, bool)
    return rate(int(np.sum(hit & among)), int(np.sum(among)))


def _bool(col: pd.Series) -> np.ndarray:
    return col.astype(float).fillna(0.0).to_numpy() == 1.0


def solver_names() -> tuple[str, ...]:
    """The registered whole-path solvers (the oracle): yardsticks, not resolvers."""
    return tuple(m.name for m in registered() if not m.is_step)


def looked_at(fr: pd.DataFrame) -> dict[str, int]:
    """``{method: setting}``: the one setting of each resolver the yardstick reads (see the
    module docstring), in sweep order."""
    out = {}
    for s, g in fr[~fr["method"].isin(solver_names())].groupby("setting", sort=True):
        m = str(g["method"].iloc[0])
        if m not in out:
            out[m] = int(s)
        elif m == "relay" and not is_seed_setting(fr[fr["setting"] == out[m]].iloc[0]) \
                and is_seed_setting(g.iloc[0]):
            out[m] = int(s)
    return out


def setting_label(g: pd.DataFrame) -> str:
    """A setting's label, else its method's name."""
    lab = g["label"].iloc[0] if "label" in g else None
    return lab if isinstance(lab, str) and lab else str(g["method"].iloc[0])


def _entry(fr: pd.DataFrame, key: list[str]) -> dict | None:
    orc = fr[fr["method"] == "oracle"]
    if orc.empty:
        return None
    orc = orc[orc["setting"] == orc["setting"].min()].set_index(key)
    bounds = {col: _bool(orc[col]) for _, col in RECALL_LEVELS if col in orc}
    entry = {"n": int(len(orc)), "feasible": rate(int(bounds["feasible"].sum()), len(orc)),
             "drive_feasible": (rate(int(bounds["drive_feasible"].sum()), len(orc))
                                if "drive_feasible" in bounds else None), "methods": []}
    for m, s in looked_at(fr).items():
        g = fr[fr["setting"] == s].set_index(key).reindex(orc.index)
        ran = g["method"].notna().to_numpy()
        m_entry = {"method": m, "setting": s, "label": setting_label(fr[fr["setting"] == s])}
        for level, col in RECALL_LEVELS:
            ok = level in g and col in bounds
            m_entry[level] = recall(_bool(g[level]), bounds[col] & ran) if ok else None
        entry["methods"].append(m_entry)
    return entry


def yardstick(runs: pd.DataFrame, pooled: bool = False) -> dict:
    """``{family: {"n", "feasible", "drive_feasible", "methods": [...]}}`` for every family
    with oracle rows (the first oracle setting); ``drive_feasible`` is ``None`` for a table
    without that column. Each method entry: ``method``, ``setting``, ``label``, and a
    :class:`Rate` per level of :data:`RECALL_LEVELS` (``None`` where the table lacks the level).
    ``pooled``: one entry ``"all"`` over the paths of every family with oracle rows (rows
    pair by ``(family, trajectory)``; a setting index is the same setting in every family)."""
    if "method" not in runs or "feasible" not in runs:
        return {}
    if pooled:
        fams = [f for f, fr in runs.groupby("family", sort=False) if (fr["method"] == "oracle").any()]
        e = _entry(runs[runs["family"].isin(fams)], ["family", "trajectory"]) if fams else None
        return {"all": e} if e is not None else {}
    out = {}
    for fam, fr in runs.groupby("family", sort=False):
        e = _entry(fr, ["trajectory"])
        if e is not None:
            out[fam] = e
    return out


def _frac(r: Rate) -> str:
    return f"{r.k}/{r.n} ({r.text()})"


def sentence(paths: str, y: dict) -> str:
    """"Of N {paths}, F are feasible (…) and D within the drives (…); the seed's relay follows
    R/F cleanly (…) and V/D drivably (…); …": every count with its share and interval, the
    recalls as shares of F and D, of each q7 resolver (the fixed base is the reference, not one). ``paths``: what the paths are ("seed_like paths")."""
    f, d = y["feasible"], y["drive_feasible"]
    head = f"Of {y['n']} {paths}, {f.k} are feasible ({f.text()})"
    head += f" and {d.k} within the drives ({d.text()})" if d is not None else ""
    parts = []
    for m in y["methods"]:
        if m["method"] == "fixed":  # the reference, no resolver: it follows no path (the tables show it)
            continue
        c, v = m["clean"], m["drivable"]
        txt = f"{m['label']} follows {_frac(c)} cleanly"
        parts.append(txt + (f" and {_frac(v)} drivably" if v is not None else ""))
    return head + ("; " + "; ".join(parts) if parts else "") + "."
