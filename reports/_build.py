"""``build_report``: a runs table in, ``report.html`` + ``report.md`` (+ figures) out."""

from __future__ import annotations

import json
import time

import numpy as np
import pandas as pd

from jaxik.core._text import md_text
from jaxik.runs import _folder

from . import _compare, _figures, _paper, _preview
from ._analysis import (
    DEFAULT_ROBUST_LEVEL,
    NOT_ASSESSED,
    RATE_NAMES,
    RATE_TITLES,
    Finding,
    failure_mode,
    findings as compute_findings,
    fmt_ci_short,
    fmt_pct,
    fmt_real,
    levels,
    summary_table,
)
from ._load import ReportError, check_runs, load_runs, runs_path, solver_methods
from ._render import Doc, to_html, to_markdown
from ._summary import summary_text

FIG_DIR = "figures"
TABLE_RATES = {"clean": "clean %", "jump": "jump %", "violation": "violation %",
               "dead_end": "dead end %", "unreachable": "unreachable %"}
TABLE_REALS = (("base_travel", "base travel (m)"), ("contour_max", "contour error (m)"))
# Figures of a report are PNG files the report itself writes; anything else in figures/
# is a stale figure of an earlier build and is removed.
FIG_SUFFIX = ".png"
STATS = ("median", "p95", "max")


def _ident(summ: pd.DataFrame, r) -> list[str]:
    many = summ["family"].nunique() > 1
    return ([r["family"]] if many else []) + [str(int(r["setting"])), r["label"], str(int(r["n"]))]


def _ident_header(summ: pd.DataFrame) -> list[str]:
    return (["family"] if summ["family"].nunique() > 1 else []) + ["setting", "method and parameters", "n"]


def _rate_cell(r, k) -> str:
    """A rate and its interval; "–" where the method does not assess the level (a NaN rate)."""
    if not np.isfinite(float(r[f"{k}_rate"])):
        return NOT_ASSESSED
    return f"{fmt_pct(r[f'{k}_rate'])} {fmt_ci_short(r[f'{k}_lo'], r[f'{k}_hi'])}"


def level_table(summ: pd.DataFrame, runs: pd.DataFrame) -> tuple[list[str], list[list[str]]]:
    """The levels, strictest first, with the dominant failure mode: one row per (family, setting)."""
    lv = levels(summ)
    header = _ident_header(summ) + [f"{RATE_TITLES.get(k, k)} % [95 % CI]" for k in lv] + ["dominant failure (share)"]
    modes = failure_mode(runs)
    rows = []
    for _, r in summ.iterrows():
        sel = ((runs["family"] == r["family"]) & (runs["setting"] == r["setting"])).to_numpy()
        m = modes[sel]
        counts = m[m != ""].value_counts()
        dom = f"{counts.index[0]} ({fmt_pct(counts.iloc[0] / sel.sum())} %)" if len(counts) else "none"
        rows.append(_ident(summ, r) + [_rate_cell(r, k) for k in lv] + [dom])
    return header, rows


def table_rows(summ: pd.DataFrame) -> tuple[list[str], list[list[str]]]:
    """The failure rates and base travel / contour error: one row per (family, setting)."""
    header = _ident_header(summ) + [TABLE_RATES[k] + " [95 % CI]" for k in RATE_NAMES if k != "clean"]
    header += [f"{title} {' / '.join(STATS)}" for _, title in TABLE_REALS]
    rows = []
    for _, r in summ.iterrows():
        row = _ident(summ, r) + [_rate_cell(r, k) for k in RATE_NAMES if k != "clean"]
        row += [" / ".join(fmt_real(r[f"{col}_{s}"]) for s in STATS) for col, _ in TABLE_REALS]
        rows.append(row)
    return header, rows


def motion_table(summ: pd.DataFrame) -> tuple[list[str], list[list[str]]] | None:
    """Reversals per second per joint (mean / p95 / max), the peak program speed against its
    drive limit and the base switches per second; ``None`` for a table without them."""
    if "reversal_rate_q1_mean" not in summ.columns:
        return None
    joints = [f"q{i}" for i in range(1, 7)]
    header = _ident_header(summ) + [f"{j} reversals/s mean / p95 / max" for j in joints]
    header += ["peak joint speed / limit p95 / max", "peak |q̇7| / v7_max max", "base switches/s mean / p95 / max"]
    tri = lambda r, c: " / ".join(fmt_real(r[f"{c}_{s}"]) for s in ("mean", "p95", "max"))  # noqa: E731
    rows = []
    for _, r in summ.iterrows():
        fixed = r.get("method") == "fixed"
        row = _ident(summ, r) + [tri(r, f"reversal_rate_{j}") for j in joints]
        row += [f"{fmt_real(r['speed_ratio_p95'])} / {fmt_real(r['speed_ratio_max'])}" if "speed_ratio_p95" in r else "–",
                "–" if fixed or "speed_ratio_q7_max" not in r else fmt_real(r["speed_ratio_q7_max"]),
                "–" if fixed or "base_switch_rate_mean" not in r else tri(r, "base_switch_rate")]
        rows.append(row)
    return header, rows


def findings_markdown(found: list[Finding]) -> str:
    """The findings as a Markdown document (also logged into the Rerun recording)."""
    e = md_text  # the findings quote labels and family names: plain text, escaped
    lines = ["# Findings", ""]
    fams = list(dict.fromkeys(f.family for f in found if f.family is not None))
    general = [f for f in found if f.family is None and f.topic != "paper"]
    lines += [f"- {e(f.text)}" for f in general]
    for fam in fams:
        lines += ["", f"## {e(fam)}", ""] if len(fams) > 1 else []
        lines += [f"- {e(f.text)}" for f in found if f.family == fam]
    paper = [f for f in found if f.topic == "paper"]
    if paper:
        lines += ["", "## The seed's scenario", ""] + [f"- {e(f.text)}" for f in paper]
    return "\n".join(lines) + "\n"


def build_report(run_dir, *, paper_runs=None, simulate_paper: bool | None = None,
                 robust_level: float = DEFAULT_ROBUST_LEVEL, runs: pd.DataFrame | None = None,
                 summary: pd.DataFrame | None = None) -> dict:
    """Turn ``run_dir/runs.parquet`` into ``report.html``, ``report.md`` and ``figures/*.png``.

    Args:
        run_dir: the sweep's output folder (or the path of its ``runs.parquet``).
        paper_runs: ``(fixed, relay)`` :class:`jaxik.Run` on the seed's scenario
            (``jaxik.paper_path()``), or a ``{"fixed", "relay"}`` mapping; shown as the
            seed's figs. 6 and 8. Or a function returning one, called when that section
            is built (``jaxik.run_sweep`` simulates the scenario meanwhile in another
            thread); if it raises, the report says so and goes on.
        simulate_paper: without ``paper_runs``, re-simulate the seed's scenario with
            :func:`jaxik.simulate` (``None``: if the folder is a sweep's (``meta.json``) or
            the sweep includes the ``paper`` family).
        robust_level: a setting is called robust when the lower 95 % bound of its
            clean-completion rate reaches this level.
        runs: the runs table itself, instead of reading ``runs.parquet`` (the report is
            still written to ``run_dir``).
        summary: the per-(family, setting) :func:`jaxik.stats.summarize` of these runs,
            when the caller has it (``jaxik.run_sweep``): it is not computed again.

    Returns:
        ``{"html", "md", "figures"}`` (paths), ``"summary"`` (the per-setting DataFrame
        whose numbers the report prints), ``"findings"`` (list of dicts: topic, family,
        text, values), ``"findings_md"`` (Markdown), ``"notes"`` and ``"paper"`` (the
        re-simulated seed's scenario of :func:`jaxik.sweeps.paper_scenario`, or ``None``).

    Raises:
        ReportError: the runs table is missing, unreadable or lacks required columns.
    """
    if not 0 <= robust_level <= 1:
        raise ValueError(f"robust_level must lie in [0, 1], got {robust_level!r}")
    src = runs_path(run_dir)
    out_dir = src.parent
    try:  # never through a link: checked before anything is computed or removed
        _folder.check_no_links(out_dir, files=("report.md", "report.html"), folders=(FIG_DIR,))
    except _folder.FolderError as exc:
        raise ReportError(str(exc)) from None
    if runs is None:
        runs = load_runs(run_dir)
    else:
        if not out_dir.is_dir():
            raise ReportError(f"{out_dir}: no such directory")
        runs = check_runs(runs)
    pair = None if callable(paper_runs) else _paper.as_pair(paper_runs)

    # Issue 9: the oracle's rows are the yardstick of the comparison only; every other part
    # of the report (summary table, best setting, figures) reads the resolvers' rows.
    versus = _compare.compare(runs) if _compare.has_oracle(runs) else {}
    preview = _preview.table(runs) if _preview.has_preview(runs) else {}  # issue 20, beside the oracle's rows
    all_runs = runs
    solvers = _compare.solver_rows(runs)
    if solvers.any() and not solvers.all():
        runs = runs[~solvers].reset_index(drop=True)
        if summary is not None and "method" in summary:
            summary = summary[~summary["method"].isin(solver_methods())].reset_index(drop=True)
    summ = summary_table(runs, summary)
    found = compute_findings(runs, summ, robust_level)
    found += [Finding("regret", fam, text, values) for fam, text, values in _compare.findings(runs, versus)]
    notes: list[str] = []
    cost: dict[str, float] = {}
    clock = time.perf_counter()

    def lap(name):
        nonlocal clock
        now = time.perf_counter()
        cost[name] = cost.get(name, 0.0) + now - clock
        clock = now

    lap("findings_s")
    strictest = levels(summ)[0] if levels(summ) else "clean"
    heat, n1 = _figures.heatmaps(summ, strictest) if strictest != "clean" else ([], [])
    heat_clean, n1b = _figures.heatmaps(summ, "clean")
    heat, n1 = heat + heat_clean, n1 + n1b
    curves = _figures.level_curves(runs, summ)
    comp, n2 = _figures.fixed_vs_relay(summ)
    dist = _figures.distributions(runs)
    notes += n1 + n2
    lap("figures_s")
    try:
        from ._paths import paths_section

        path_fig, path_head, path_rows, n3 = paths_section(out_dir, runs)
    except Exception as exc:  # noqa: BLE001 - a family that cannot be redrawn must not lose the report
        path_fig, path_head, path_rows, n3 = None, [], [], [f"The paths could not be drawn ({type(exc).__name__}: {exc})."]
    notes += n3
    lap("paths_s")

    scenario = None
    if callable(paper_runs):
        try:
            pair = _paper.as_pair(paper_runs())
        except Exception as exc:  # noqa: BLE001 - the sweep's report must not be lost to it
            notes.append(f"The seed's scenario could not be simulated ({type(exc).__name__}: {exc}).")
    elif pair is None:
        # A sweep folder (meta.json, written by jaxik.run_sweep) or the paper family: the
        # same rule whoever builds the report, so run_sweep and `python -m reports` agree;
        # a sweep run without the scenario records so in meta.json ("paper": false).
        meta_paper = _meta(out_dir).get("paper")
        auto = "paper" in set(runs["family"]) or ((out_dir / "meta.json").is_file() and meta_paper is not False)
        want = auto if simulate_paper is None else simulate_paper
        if want:
            try:
                scenario, note = _paper.simulate_from_sweep(summ, out_dir)
                pair = scenario[0][1:]
            except Exception as exc:  # noqa: BLE001 - the sweep's report must not be lost to it
                pair, note = None, f"The seed's scenario could not be simulated ({type(exc).__name__}: {exc})."
            if note:
                notes.append(note)
    lap("paper_simulate_s")
    paper_figs = []
    if pair is not None:
        titles = {"fixed": "The seed's scenario, fixed base (cf. the seed's fig. 6)",
                  "relay": "The seed's scenario, with the q7 generator (cf. the seed's fig. 8)"}
        for method, run in zip(("fixed", "relay"), pair):
            ev = _paper.events(run)
            name = {"fixed": "Fixed base", "relay": "With the q7 generator"}[method]
            found.append(Finding("paper", None, _paper.describe(name, ev), {"method": method, **ev}))
            paper_figs.append(_figures.paper_figure(f"paper_{method}", titles[method], run))
    lap("paper_figures_s")

    # ------------------------------------------------------------ the document
    doc = Doc()
    title = f"Robustness report — {out_dir.resolve().name}"
    doc.h(1, title)
    summary_par = summary_text(all_runs, summ)
    doc.p(summary_par)
    doc.h(2, "Success levels per method and setting (strictest first)")
    header, rows = level_table(summ, runs)
    doc.table(header, rows, left={header.index("method and parameters"), len(header) - 1}
              | ({0} if "family" in header else set()))
    if any(NOT_ASSESSED in row for row in rows):
        doc.note(f"{NOT_ASSESSED}: a level the method does not assess (the oracle decides the clean level only; "
                 "its smooth and drivable are not assessed, not zero).")
    doc.h(2, "Findings")
    md_findings = f"# Summary\n\n{md_text(summary_par)}\n\n" + findings_markdown(found)
    general = [f.text for f in found if f.family is None and f.topic != "paper"]
    doc.ul(general)
    fams = list(dict.fromkeys(f.family for f in found if f.family is not None))
    for fam in fams:
        if len(fams) > 1:
            doc.h(3, fam)
        doc.ul(f.text for f in found if f.family == fam)
    doc.h(2, "Levels against their thresholds")
    if curves:
        doc.figures(curves)
    else:
        doc.note("Not shown: the runs table lacks the per-run columns of the levels (smooth, drivable, "
                 "reversal_rate_q*, max_qdot_q*).")
    if versus:  # the methods comparison (reports/_compare.py, issue 9) after the levels
        _compare.section(doc, versus)
    preview_figs = [_preview.figure(preview)] if preview else []
    if preview:
        _preview.section(doc, preview, preview_figs)
    doc.h(2, "Failures, base travel and contour error per setting")
    header, rows = table_rows(summ)
    doc.table(header, rows, left={header.index("method and parameters")} | ({0} if "family" in header else set()))
    mt = motion_table(summ)
    if mt is not None:
        doc.h(2, "Joint reversals, joint speed and base switches per setting")
        # Two tables of at most 10 columns each, so that neither needs a horizontal scroll.
        k = len(_ident_header(summ))
        left = {mt[0].index("method and parameters")} | ({0} if "family" in mt[0] else set())
        for cols in (list(range(k + 6)), list(range(k)) + list(range(k + 6, len(mt[0])))):
            doc.table([mt[0][i] for i in cols], [[r[i] for i in cols] for r in mt[1]], left=left)
        doc.p("Reversals per second divide by each run's own path time (or its stop time, if earlier); the peak "
              "joint speed is the largest max|q̇_i| / ω_i,max over joints 1..6 (a jump shows as a large ratio). "
              "The fixed base never moves, so it has no base columns.")
    varied = {k: v for k, v in summ.attrs.get("varied", {}).items() if v}
    if varied:
        doc.p("Parameters varied: " + "; ".join(f"{f} {m}: {', '.join(v)}" for (f, m), v in varied.items())
              + ". Every other setting column is constant within its method; the fixed base reads no generator "
                "parameter, so none is shown for it.")
    doc.h(2, f"{RATE_TITLES.get(strictest, strictest).capitalize()} and clean completion over the J_th × q̇7* grid")
    if heat:
        doc.figures(heat)
    doc.h(2, "Fixed base vs relay")
    if comp:
        doc.figures(comp)
    doc.h(2, "Distributions per method")
    doc.figures(dist)
    doc.h(2, "Paths")
    if path_fig is not None:
        doc.figures([path_fig])
    if path_rows:
        doc.table(path_head, path_rows, left={0})
        doc.p("Measured on the first paths of each family with their sweep's seed; \"inside the fixed base's "
              "reach\" means the IK at q7 = 0 has a solution there (docs/method.md, \"Workspace, measured\").")
    doc.h(2, "The seed's scenario (figs. 6 and 8)")
    if paper_figs:
        doc.ul(f.text for f in found if f.topic == "paper")
        doc.figures(paper_figs)
    else:
        doc.note("Not shown: the sweep does not include the seed's scenario (family 'paper') and no runs of it "
                 "were given.")
    doc.h(2, "How to read this report")
    doc.p(f"Source: {src.name} ({len(all_runs)} runs, one per trajectory and setting). Success is counted in four "
          "levels, each the previous one and more (docs/method.md, \"Success levels\"): completed (no stop); "
          "clean (completed, no jump |Δq_i|/dt above the jump speed and no joint at or beyond its limit); smooth "
          "(clean, and every joint's velocity reversals per second of path time at most max_reversal_rate); "
          "drivable (smooth, every program speed within its drive limit and the contour error under the "
          "rate-limited drives within contour_tol). The strictest level leads. Rates are fractions of a "
          "setting's n trajectories with 95 % Wilson intervals; differences of rates carry Newcombe's score "
          "interval. Feasible: the oracle finds a clean base motion on its q7 grid; within the drives: one "
          "that also keeps every joint and base rate within its drive limit (docs/method.md, \"The feasibility "
          "oracle\"); recall: a method's clean (drivable) paths among the feasible (within the drives) ones. "
          "Base travel is Σ|Δq7|; the contour error is the largest distance between the tool point drawn by "
          "rate-limited drives and the program path, over the run until its stop.")
    for n in notes:
        doc.note(n)

    # ------------------------------------------------------------ writing
    figs = heat + curves + preview_figs + comp + dist + ([path_fig] if path_fig is not None else []) + paper_figs
    fig_dir = out_dir / FIG_DIR
    fig_dir.mkdir(exist_ok=True)
    fig_paths = []
    for f in figs:  # jaxik.runs._folder.write_file: never through a link, an OSError names the file
        p = fig_dir / f"{f.name}{FIG_SUFFIX}"
        _folder.write_file(p, f.png)
        fig_paths.append(p)
    written = {p.name for p in fig_paths}
    for p in fig_dir.iterdir():  # no stale figure of an earlier build stays (a link is never followed)
        if p.is_file() and not p.is_symlink() and p.name not in written:
            p.unlink()
    md_path, html_path = out_dir / "report.md", out_dir / "report.html"
    _folder.write_file(md_path, to_markdown(doc, FIG_DIR))
    _folder.write_file(html_path, to_html(doc, title))
    lap("write_s")
    return {
        "html": html_path, "md": md_path, "figures": fig_paths, "summary": summ,
        "findings": [f.as_dict() for f in found], "findings_md": md_findings, "notes": notes,
        "paper": scenario, "compare": versus, "preview": preview, "cost": cost,
    }


def _meta(out_dir) -> dict:
    try:
        data = json.loads((out_dir / "meta.json").read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}
