"""The methods compared on the same paths, against the feasibility oracle (issue 9, section 4).

Only for runs tables with an ``oracle`` setting: per family, the oracle's rows say which
paths ANY base motion follows cleanly (``feasible``) and at what least peak J
(``J_star``). Every other setting of the family ran on the same trajectory ids, so
rows pair by ``(family, trajectory)``:

- per setting: the clean rate (Wilson 95 %), the clean rate among oracle-feasible
  paths only (the method's *recall* of what is achievable) and the feasible share;
- per pair of methods (each method's first setting in sweep order, i.e. the seed's
  relay, chosen before looking at the results so that the test is not of a best-of-N): an
  exact McNemar test on the discordant pairs (the two-sided binomial test of ``b`` in ``b + c``
  trials at 1/2, in integer arithmetic: :func:`binomial_two_sided`);
- a failure taxonomy of the rows that are not clean, one cause each, first match of:
  dead end (and whether q7 had reached its limit: ``max_limit_ratio_q7 >= 0.99``),
  unreachable, q7 limit, joint limit (the joint with most limit steps), jump; and,
  on its own, out of time (the run ended before the path did: no stop, ``progress < 1``);
- the optimality gap: the method's peak J (max of the enabled ``max_J*``) minus
  ``J_star``, on the paths it completes cleanly (``J_star`` is finite there whenever the
  method's motions lie on the oracle's grid, the soundness theorem);
- findings: "of N paths, F are feasible; the relay completes R of them; the gradient G".
"""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd

from jaxik.stats._yardstick import Rate, rate, recall
from jaxik.table import INDICATORS, JOINTS6

LIMIT_NEAR = 0.99  # a dead end "at the q7 limit": |q7| reached 99 % of q7_max


def solver_rows(runs: pd.DataFrame) -> np.ndarray:
    """Rows of whole-path solvers (the oracle): yardsticks, not resolvers."""
    from ._load import solver_methods

    return runs["method"].astype(str).isin(solver_methods()).to_numpy()


def has_oracle(runs: pd.DataFrame) -> bool:
    return "method" in runs and bool((runs["method"] == "oracle").any()) and "feasible" in runs


def binomial_two_sided(k: int, d: int) -> float:
    """The exact two-sided p-value of ``k`` successes in ``d`` fair trials:
    ``min(1, 2 P(X <= min(k, d - k)))`` for X ~ Binomial(d, 1/2) (the distribution is
    symmetric, so this is the sum of every outcome no more likely than ``k``, as
    ``scipy.stats.binomtest(k, d, 0.5)`` computes it). Summed in integers and divided once,
    so it is the correctly rounded value; importing scipy.stats for it cost ~0.6 s and
    ~60 MB of the main job (benchmarks/README.md, "The main job's CPU")."""
    m = min(k, d - k)
    term, tail = 1, 1  # C(d, 0)
    for i in range(1, m + 1):
        term = term * (d - i + 1) // i
        tail += term
    return min(1.0, 2 * tail / 2 ** d)


def mcnemar(a, b) -> dict:
    """Exact McNemar test of two paired boolean outcomes (same paths): ``a`` vs ``b``.

    Returns the table's discordant counts ``b_only_a`` (a clean, b not), ``b_only_b``,
    the concordant ``both`` / ``neither``, ``n`` and the two-sided exact p-value of the
    binomial test of ``b_only_a`` in ``b_only_a + b_only_b`` trials at 1/2
    (:func:`binomial_two_sided`; 1 when no pair is discordant).
    """
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    if a.shape != b.shape:
        raise ValueError(f"mcnemar: paired outcomes must have one shape, got {a.shape} and {b.shape}")
    only_a, only_b = int(np.sum(a & ~b)), int(np.sum(~a & b))
    d = only_a + only_b
    p = binomial_two_sided(only_a, d) if d > 0 else 1.0
    return {"only_a": only_a, "only_b": only_b, "both": int(np.sum(a & b)), "neither": int(np.sum(~a & ~b)),
            "n": int(a.size), "p": p}


def peak_J(rows: pd.DataFrame) -> np.ndarray:
    """The peak over the run of the enabled indicators' max (``max_J*`` where ``J*_on``)."""
    vals = np.stack([rows[f"max_{j}"].to_numpy(float) for j in INDICATORS], -1)
    on = np.stack([rows[f"{j}_on"].to_numpy(bool) if f"{j}_on" in rows else np.ones(len(rows), bool)
                   for j in INDICATORS], -1)
    return np.max(np.where(on, vals, -np.inf), -1)


def cause(row) -> str:
    """The failure cause of one row that is not clean (see the module docstring)."""
    if row.get("method") == "oracle":
        b = row.get("blocking")
        if b in ("reach", "jump", "q7 limit"):
            return {"reach": "unreachable"}.get(b, b)
        return f"joint limit ({b[:2]})" if isinstance(b, str) and b.endswith(" limit") else "other"
    if row["stop_reason"] == "dead end":
        at = row.get("max_limit_ratio_q7", np.nan) >= LIMIT_NEAR
        return "dead end (q7 at its limit)" if at else "dead end (q7 inside its limits)"
    if row["stop_reason"] == "unreachable":
        return "unreachable"
    if row.get("limit_steps_q7", 0) > 0:
        return "q7 limit"
    steps = [row.get(f"limit_steps_{j}", 0) for j in JOINTS6]
    if max(steps) > 0:
        return f"joint limit ({JOINTS6[int(np.argmax(steps))]})"
    if row.get("has_jump", False):
        return "jump"
    return "other"


def _as_dict(r: Rate) -> dict:
    return {"k": r.k, "n": r.n, "rate": r.rate, "lo": r.lo, "hi": r.hi}


def _rate(k: int, n: int) -> dict:
    return _as_dict(rate(k, n))


def _pct(r: dict) -> str:
    if not r["n"]:
        return "– (n = 0)"
    return f"{100 * r['rate']:.1f} % [{100 * r['lo']:.1f}, {100 * r['hi']:.1f}] ({r['k']}/{r['n']})"


def _name(g: pd.DataFrame) -> str:
    label = g["label"].iloc[0] if "label" in g and isinstance(g["label"].iloc[0], str) and g["label"].iloc[0] else ""
    return f"{label or g['method'].iloc[0]} (setting {int(g['setting'].iloc[0])})"


def compare(runs: pd.DataFrame) -> dict:
    """The comparison of every family with oracle rows: ``{family: {...}}`` (see the module
    docstring); values are plain numbers, so tests and findings read the same table."""
    out = {}
    for fam, fr in runs.groupby("family", sort=False):
        orc = fr[fr["method"] == "oracle"]
        if orc.empty:
            continue
        orc = orc[orc["setting"] == orc["setting"].min()].set_index("trajectory")
        feasible = orc["feasible"].astype(float) == 1.0
        drive = (orc["drive_feasible"].astype(float) == 1.0).to_numpy() if "drive_feasible" in orc else None
        J_star = orc["J_star"].astype(float)
        ids = orc.index.to_numpy()
        settings = []
        clean_by = {}
        for s, g in fr[fr["method"] != "oracle"].groupby("setting", sort=True):
            g = g.set_index("trajectory").reindex(ids)
            ok = g["clean"].notna().to_numpy()
            clean = g["clean"].fillna(False).to_numpy(bool)
            f = feasible.to_numpy() & ok
            pk = peak_J(g.reset_index())
            done = clean & np.isfinite(J_star.to_numpy())
            gap = pk[done] - J_star.to_numpy()[done]
            bad = g[~clean & ok].reset_index()
            causes = bad.apply(cause, axis=1).value_counts().to_dict() if len(bad) else {}
            timeout = int(np.sum(ok & (g["stop_reason"].to_numpy() == "none") & (g["progress"].to_numpy(float) < 1)))
            settings.append({
                "setting": int(s), "method": g["method"].iloc[0], "name": _name(g.reset_index()),
                "clean": _rate(int(clean.sum()), int(ok.sum())),
                "recall": _as_dict(recall(clean, f)),
                "drive_recall": (_as_dict(recall(g["drivable"].fillna(False).to_numpy(bool), drive & ok))
                                 if drive is not None and "drivable" in g else None),
                "clean_infeasible": int((clean & ~feasible.to_numpy()).sum()),
                "regret": int((f & ~clean).sum()),
                "gap": {"n": int(gap.size), "median": float(np.median(gap)) if gap.size else float("nan"),
                        "p95": float(np.percentile(gap, 95)) if gap.size else float("nan"),
                        "min": float(gap.min()) if gap.size else float("nan")},
                "causes": {k: int(v) for k, v in causes.items()}, "out_of_time": timeout,
            })
            clean_by[int(s)] = clean
        o_bad = orc[~feasible].reset_index()
        o_causes = o_bad.apply(cause, axis=1).value_counts().to_dict() if len(o_bad) else {}
        first = {}
        for st in settings:
            first.setdefault(st["method"], st)
        pairs = []
        for a, b in itertools.combinations(first.values(), 2):
            t = mcnemar(clean_by[a["setting"]], clean_by[b["setting"]])
            pairs.append({"a": a["name"], "b": b["name"], **t})
        out[fam] = {
            "n": int(len(orc)), "feasible": _rate(int(feasible.sum()), int(len(orc))),
            "drive_feasible": _rate(int(drive.sum()), int(len(orc))) if drive is not None else None,
            "J_star_median": float(np.median(J_star[feasible])) if feasible.any() else float("nan"),
            "oracle_causes": {k: int(v) for k, v in o_causes.items()},
            "settings": settings, "pairs": pairs, "first": {m: s["setting"] for m, s in first.items()},
        }
    return out


def regret_text(fam: str, c: dict) -> str:
    """The regret finding of one family: the feasible paths each method's first setting misses."""
    by = {s["setting"]: s for s in c["settings"]}
    miss = [f"{by[sid]['name']} {by[sid]['regret']}" for m, sid in c["first"].items()]
    text = (f"Feasible {fam} paths missed (not clean), of {c['feasible']['k']}: " + ", ".join(miss) + ".")
    unsound = [s for s in c["settings"] if s["clean_infeasible"] > 0]
    if unsound:
        text += (" Clean but oracle-infeasible (off the oracle's grid): "
                 + ", ".join(f"{s['name']} {s['clean_infeasible']}" for s in unsound) + ".")
    return text


def findings(runs: pd.DataFrame, table: dict | None = None) -> list[tuple[str, str, dict]]:
    """``(family, text, values)`` of the regret findings, one per family with an oracle."""
    table = compare(runs) if table is None else table
    return [(fam, regret_text(fam, c), {"n": c["n"], "feasible": c["feasible"]["k"],
                                         **{f"recall_{m}": next(s["recall"]["k"] for s in c["settings"]
                                                                if s["setting"] == sid)
                                            for m, sid in c["first"].items()}})
            for fam, c in table.items() if c["first"]]  # an oracle-only family has no regret


def section(doc, table: dict) -> None:
    """The report's section "Methods against the oracle" (``doc``: reports._render.Doc)."""
    doc.h(2, "Methods against the feasibility oracle")
    doc.p("The oracle (method 'oracle') decides for each path whether ANY base motion on the q7 grid "
          "(h = q̇7*·dt) follows it cleanly, and the least achievable peak J (J*). Every method ran on the "
          "same trajectory ids, so rates pair path by path; every rate here is over the oracle's paths. Recall: the clean rate among oracle-feasible "
          "paths; drivable recall: the drivable rate among the paths some plan follows cleanly within the drives' "
          "rate limits (drive_feasible; the drivable level also bounds reversal rates and the contour error, "
          "which that bound does not check). McNemar: exact binomial test on the discordant pairs of each method's first setting. "
          "Gap: the method's peak J minus J* on the paths it completes cleanly.")
    for fam, c in table.items():
        within = f", within the drives {_pct(c['drive_feasible'])}" if c.get("drive_feasible") else ""
        doc.h(3, f"{fam}: {c['n']} paths, feasible {_pct(c['feasible'])}{within}")
        head = ["setting", "clean [95 % CI]", "recall on feasible [95 % CI]",
                "drivable recall on within the drives [95 % CI]", "regret", "gap median", "gap p95",
                "failures (not clean)", "out of time"]
        rows = []
        for s in c["settings"]:
            causes = ", ".join(f"{k} {v}" for k, v in sorted(s["causes"].items(), key=lambda kv: -kv[1])) or "–"
            dr = _pct(s["drive_recall"]) if s.get("drive_recall") else "–"
            rows.append([s["name"], _pct(s["clean"]), _pct(s["recall"]), dr, str(s["regret"]),
                         f"{s['gap']['median']:.3f}" if s["gap"]["n"] else "–",
                         f"{s['gap']['p95']:.3f}" if s["gap"]["n"] else "–", causes, str(s["out_of_time"])])
        oc = ", ".join(f"{k} {v}" for k, v in sorted(c["oracle_causes"].items(), key=lambda kv: -kv[1])) or "–"
        rows.append(["oracle", _pct(c["feasible"]), "100 % (by definition)", "–", "0", "0", "0",
                     f"blocking: {oc}", "–"])
        doc.table(head, rows, left={0, 7})
        if c["pairs"]:
            ph = ["A", "B", "A clean, B not", "B clean, A not", "both", "neither", "exact McNemar p"]
            doc.table(ph, [[p["a"], p["b"], str(p["only_a"]), str(p["only_b"]), str(p["both"]), str(p["neither"]),
                            f"{p['p']:.3g}"] for p in c["pairs"]], left={0, 1})
