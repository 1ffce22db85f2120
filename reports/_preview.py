"""The preview generator's look-ahead curve (issue 20): recall and cost against the horizon.

For runs tables with ``preview`` rows, per family: each preview setting's clean rate and,
where the family has oracle rows (paired by trajectory, as in :mod:`reports._compare`),
its *recall* (clean among oracle-feasible paths) and *drivable recall* (drivable among
``drive_feasible`` paths), against its ``horizon``, beside the relay (no look-ahead: 0 s)
and the oracle (the whole path: recall 1 by definition). The cost of a setting is its IK
solutions per step, from its parameters (:func:`jaxik.methods._preview.ik_per_step`: the
program's, plus a plan's every ``replan`` steps); the relay's is at most 3 (its program and
its two probes). Measured step times: ``benchmarks/bench_preview.py``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from jaxik.methods._preview import ik_per_step
from jaxik.stats import wilson

from ._figures import COLORS, FigureOut, _png

RELAY_IK = 3  # the relay's IK solutions per step, at most (benchmarks/README.md)


def has_preview(runs: pd.DataFrame) -> bool:
    return "method" in runs and bool((runs["method"] == "preview").any()) and "horizon" in runs


def _rate(mask: np.ndarray, among: np.ndarray | None) -> dict:
    pool = np.ones(mask.shape, bool) if among is None else among
    k, n = int(np.sum(mask & pool)), int(np.sum(pool))
    lo, hi = wilson(k, n)
    return {"k": k, "n": n, "rate": k / n if n else float("nan"), "lo": float(lo), "hi": float(hi)}


def table(runs: pd.DataFrame) -> dict:
    """``{family: [point, ...]}``, a point per preview setting (by horizon) and per relay
    setting: its label, horizon, cost and rates (plain numbers; see the module docstring)."""
    out = {}
    for fam, fr in runs.groupby("family", sort=False):
        if not (fr["method"] == "preview").any():
            continue
        orc = fr[fr["method"] == "oracle"]
        feasible = drive = None
        if len(orc) and "feasible" in orc:
            orc = orc[orc["setting"] == orc["setting"].min()].set_index("trajectory")
            feasible, drive = (orc[c].astype(float) == 1.0 for c in ("feasible", "drive_feasible"))
        points = []
        for s, g in fr[fr["method"].isin(["preview", "relay"])].groupby("setting", sort=True):
            g = g.set_index("trajectory")
            clean, drivable = g["clean"].astype(bool), g["drivable"].astype(bool)
            preview = g["method"].iloc[0] == "preview"
            p = {"setting": int(s), "method": g["method"].iloc[0],
                 "label": str(g["label"].iloc[0]) if "label" in g and isinstance(g["label"].iloc[0], str) else "",
                 "horizon": float(g["horizon"].iloc[0]) if preview else 0.0,
                 "window": int(g["window"].iloc[0]) if preview else 0,
                 "far": int(g["far"].iloc[0]) if preview and "far" in g else 0,
                 "replan": int(g["replan"].iloc[0]) if preview else 1,
                 "ik_per_step": (ik_per_step(g["window"].iloc[0], g["far"].iloc[0] if "far" in g else 0,
                                             g["replan"].iloc[0]) if preview else float(RELAY_IK)),
                 "clean": _rate(clean.to_numpy(), None)}
            if feasible is not None:
                f = feasible.reindex(g.index).fillna(False).to_numpy(bool)
                dr = drive.reindex(g.index).fillna(False).to_numpy(bool)
                p["recall"] = _rate(clean.to_numpy(), f)
                p["drive_recall"] = _rate(drivable.to_numpy(), dr)
            points.append(p)
        points.sort(key=lambda p: (p["method"] != "relay", p["horizon"], p["ik_per_step"]))
        out[fam] = points
    return out


def _pct(r: dict) -> str:
    if not r["n"]:
        return "– (n = 0)"
    return f"{100 * r['rate']:.1f} % [{100 * r['lo']:.1f}, {100 * r['hi']:.1f}] ({r['k']}/{r['n']})"


def figure(tab: dict) -> FigureOut:
    """Recall (or, without an oracle, the clean rate) against the horizon, per family: the
    relay at 0 s, each preview setting at its horizon, with 95 % Wilson intervals."""
    fig = Figure(figsize=(10, 3.6), layout="constrained")
    ax_r, ax_c = fig.subplots(1, 2)
    colors = [COLORS["relay"], COLORS["gradient"], COLORS["fixed"], COLORS["oracle"], "#7f7f7f", "#bcbd22"]
    for j, (fam, points) in enumerate(tab.items()):
        key = "recall" if "recall" in points[0] else "clean"
        x = np.array([p["horizon"] for p in points])
        r = np.array([p[key]["rate"] for p in points])
        lo, hi = np.array([p[key]["lo"] for p in points]), np.array([p[key]["hi"] for p in points])
        c = colors[j % len(colors)]
        ax_r.errorbar(x, r, yerr=np.clip(np.vstack([r - lo, hi - r]), 0, None), fmt="o-", capsize=3, color=c,
                      label=f"{fam} ({key})")
        if "drive_recall" in points[0]:
            ax_r.plot(x, [p["drive_recall"]["rate"] for p in points], "s--", color=c, alpha=0.6,
                      label=f"{fam} (drivable recall)")
        ax_c.plot([p["ik_per_step"] for p in points], r, "o", color=c, label=fam)
    ax_r.axhline(0.95, color="#999", lw=0.8, ls=":")
    ax_r.set_xlabel("horizon (s); 0 = the relay")
    ax_r.set_ylabel("rate")
    ax_r.set_ylim(0, 1.05)
    ax_r.legend(fontsize=7)
    ax_r.grid(alpha=0.3)
    ax_c.set_xscale("log")
    ax_c.set_xlabel("IK solutions per step (relay: 3)")
    ax_c.set_ylabel("recall" if "recall" in next(iter(tab.values()))[0] else "clean rate")
    ax_c.set_ylim(0, 1.05)
    ax_c.grid(alpha=0.3)
    fig.suptitle("The preview generator: look-ahead against recall and cost", fontsize=10)
    return FigureOut("preview_horizon", "Preview: recall against horizon and cost",
                     "Recall: clean among oracle-feasible paths (solid; dashed: drivable among drive-feasible); "
                     "0 s is the relay; the oracle, which sees the whole path, has recall 1 by definition. "
                     "Cost: IK solutions per step from each setting's parameters.", _png(fig))


def section(doc, tab: dict, figs) -> None:
    """The report's section "The preview generator: look-ahead against recall and cost"."""
    doc.h(2, "The preview generator: look-ahead against recall and cost")
    doc.p("Each preview setting looks its horizon ahead along the program path (docs/method.md, \"The preview "
          "generator\"). Recall: the clean rate among the paths the oracle finds feasible; drivable recall: the "
          "drivable rate among its drive-feasible paths. The relay looks 0 s ahead; the oracle the whole path "
          "(recall 1 by definition). Cost: IK solutions per step, 1 + (samples·cells + 9)/replan for the "
          "preview (docs/method.md), at most 3 for the relay (measured step times: benchmarks/README.md).")
    for fam, points in tab.items():
        doc.h(3, fam)
        head = ["setting", "horizon (s)", "window", "far", "replan", "IK per step", "clean [95 % CI]"]
        with_oracle = "recall" in points[0]
        if with_oracle:
            head += ["recall [95 % CI]", "drivable recall [95 % CI]"]
        rows = []
        for p in points:
            name = f"{p['label'] or p['method']} (setting {p['setting']})"
            row = [name, f"{p['horizon']:g}", str(p["window"]) if p["method"] == "preview" else "–",
                   str(p["far"]) if p["method"] == "preview" else "–",
                   str(p["replan"]) if p["method"] == "preview" else "–", f"{p['ik_per_step']:.1f}", _pct(p["clean"])]
            if with_oracle:
                row += [_pct(p["recall"]), _pct(p["drive_recall"])]
            rows.append(row)
        doc.table(head, rows, left={0})
    doc.figures(figs)
