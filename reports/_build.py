"""``build_report``: a runs table in, ``report.html`` + ``report.md`` (+ figures) out."""

from __future__ import annotations


import pandas as pd

from . import _compare, _figures, _paper
from ._analysis import (
    DEFAULT_ROBUST_LEVEL,
    RATE_NAMES,
    Finding,
    findings as compute_findings,
    fmt_rate,
    fmt_real,
    summary_table,
)
from ._load import ReportError, check_runs, load_runs, runs_path, solver_methods
from ._render import Doc, to_html, to_markdown

FIG_DIR = "figures"
TABLE_RATES = {"clean": "clean %", "jump": "jump %", "violation": "violation %",
               "dead_end": "dead end %", "unreachable": "unreachable %"}
TABLE_REALS = (("base_travel", "base travel (m)"), ("contour_max", "contour error (m)"))
STATS = ("median", "p95", "max")


def table_rows(summ: pd.DataFrame) -> tuple[list[str], list[list[str]]]:
    """The summary table as strings: one row per (family, setting)."""
    many = summ["family"].nunique() > 1
    header = (["family"] if many else []) + ["setting", "method and parameters", "n"]
    header += [TABLE_RATES[k] + " [95 % CI]" for k in RATE_NAMES]
    header += [f"{title} {s}" for _, title in TABLE_REALS for s in STATS]
    rows = []
    for _, r in summ.iterrows():
        row = ([r["family"]] if many else []) + [str(int(r["setting"])), r["label"], str(int(r["n"]))]
        row += [fmt_rate(r[f"{k}_rate"], r[f"{k}_lo"], r[f"{k}_hi"]) for k in RATE_NAMES]
        row += [fmt_real(r[f"{col}_{s}"]) for col, _ in TABLE_REALS for s in STATS]
        rows.append(row)
    return header, rows


def findings_markdown(found: list[Finding]) -> str:
    """The findings as a Markdown document (also logged into the Rerun recording)."""
    lines = ["# Findings", ""]
    fams = list(dict.fromkeys(f.family for f in found if f.family is not None))
    general = [f for f in found if f.family is None and f.topic != "paper"]
    lines += [f"- {f.text}" for f in general]
    for fam in fams:
        lines += ["", f"## {fam}", ""] if len(fams) > 1 else []
        lines += [f"- {f.text}" for f in found if f.family == fam]
    paper = [f for f in found if f.topic == "paper"]
    if paper:
        lines += ["", "## The seed's scenario", ""] + [f"- {f.text}" for f in paper]
    return "\n".join(lines) + "\n"


def build_report(run_dir, *, paper_runs=None, simulate_paper: bool | None = None,
                 robust_level: float = DEFAULT_ROBUST_LEVEL, runs: pd.DataFrame | None = None,
                 summary: pd.DataFrame | None = None) -> dict:
    """Turn ``run_dir/runs.parquet`` into ``report.html``, ``report.md`` and ``figures/*.png``.

    Args:
        run_dir: the sweep's output folder (or the path of its ``runs.parquet``).
        paper_runs: ``(fixed, relay)`` :class:`jaxik.Run` on the seed's scenario
            (``jaxik.paper_path()``), or a ``{"fixed", "relay"}`` mapping; shown as the
            seed's figs. 6 and 8.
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
    if runs is None:
        runs = load_runs(run_dir)
    else:
        if not out_dir.is_dir():
            raise ReportError(f"{out_dir}: no such directory")
        runs = check_runs(runs)
    pair = _paper.as_pair(paper_runs)

    # Issue 9: the oracle's rows are the yardstick of the comparison only; every other part
    # of the report (summary table, best setting, figures) reads the resolvers' rows.
    versus = _compare.compare(runs) if _compare.has_oracle(runs) else {}
    solvers = _compare.solver_rows(runs)
    if solvers.any() and not solvers.all():
        runs = runs[~solvers].reset_index(drop=True)
        if summary is not None and "method" in summary:
            summary = summary[~summary["method"].isin(solver_methods())].reset_index(drop=True)
    summ = summary_table(runs, summary)
    found = compute_findings(runs, summ, robust_level)
    found += [Finding("regret", fam, text, values) for fam, text, values in _compare.findings(runs, versus)]
    notes: list[str] = []

    heat, n1 = _figures.heatmaps(summ)
    comp, n2 = _figures.fixed_vs_relay(summ)
    dist = _figures.distributions(runs)
    notes += n1 + n2

    scenario = None
    if pair is None:
        # A sweep folder (meta.json, written by jaxik.run_sweep) or the paper family: the
        # same rule whoever builds the report, so run_sweep and `python -m reports` agree.
        auto = "paper" in set(runs["family"]) or (out_dir / "meta.json").is_file()
        want = auto if simulate_paper is None else simulate_paper
        if want:
            try:
                scenario, note = _paper.simulate_from_sweep(summ, out_dir)
                pair = scenario[0][1:]
            except Exception as exc:  # noqa: BLE001 - the sweep's report must not be lost to it
                pair, note = None, f"The seed's scenario could not be simulated ({type(exc).__name__}: {exc})."
            if note:
                notes.append(note)
    paper_figs = []
    if pair is not None:
        titles = {"fixed": "The seed's scenario, fixed base (cf. the seed's fig. 6)",
                  "relay": "The seed's scenario, with the q7 generator (cf. the seed's fig. 8)"}
        for method, run in zip(("fixed", "relay"), pair):
            ev = _paper.events(run)
            name = {"fixed": "Fixed base", "relay": "With the q7 generator"}[method]
            found.append(Finding("paper", None, _paper.describe(name, ev), {"method": method, **ev}))
            paper_figs.append(_figures.paper_figure(f"paper_{method}", titles[method], run))

    # ------------------------------------------------------------ the document
    doc = Doc()
    title = f"Robustness report — {out_dir.resolve().name}"
    doc.h(1, title)
    doc.p(f"Source: {src.name} ({len(runs)} runs, one per trajectory and setting). A run is clean when it "
          "completes the path with no jump (|Δq_i|/dt above the jump speed) and no joint at or beyond its "
          "limit. Rates are fractions of a setting's trajectories with 95 % Wilson intervals; differences of "
          "rates carry Newcombe's score interval. Base travel is Σ|Δq7|; the contour error is the largest "
          "distance between the tool point drawn by rate-limited drives and the program path.")
    doc.h(2, "Findings")
    md_findings = findings_markdown(found)
    general = [f.text for f in found if f.family is None and f.topic != "paper"]
    doc.ul(general)
    fams = list(dict.fromkeys(f.family for f in found if f.family is not None))
    for fam in fams:
        if len(fams) > 1:
            doc.h(3, fam)
        doc.ul(f.text for f in found if f.family == fam)
    doc.h(2, "Summary per method and setting")
    header, rows = table_rows(summ)
    doc.table(header, rows, left={header.index("method and parameters")} | ({0} if "family" in header else set()))
    varied = {k: v for k, v in summ.attrs.get("varied", {}).items() if v}
    if varied:
        doc.p("Parameters varied: " + "; ".join(f"{f} {m}: {', '.join(v)}" for (f, m), v in varied.items())
              + ". Every other setting column is constant within its method.")
    if versus:
        _compare.section(doc, versus)
    doc.h(2, "Clean completion over the J_th × q̇7* grid")
    if heat:
        doc.figures(heat)
    doc.h(2, "Fixed base vs relay")
    if comp:
        doc.figures(comp)
    doc.h(2, "Distributions of base travel and contour error")
    doc.figures(dist)
    doc.h(2, "The seed's scenario (figs. 6 and 8)")
    if paper_figs:
        doc.ul(f.text for f in found if f.topic == "paper")
        doc.figures(paper_figs)
    else:
        doc.note("Not shown: the sweep does not include the seed's scenario (family 'paper') and no runs of it "
                 "were given.")
    for n in notes:
        doc.note(n)

    # ------------------------------------------------------------ writing
    figs = heat + comp + dist + paper_figs
    fig_dir = out_dir / FIG_DIR
    fig_dir.mkdir(exist_ok=True)
    fig_paths = []
    for f in figs:
        p = fig_dir / f"{f.name}.png"
        p.write_bytes(f.png)
        fig_paths.append(p)
    md_path, html_path = out_dir / "report.md", out_dir / "report.html"
    md_path.write_text(to_markdown(doc, FIG_DIR), encoding="utf-8")
    html_path.write_text(to_html(doc, title), encoding="utf-8")
    return {
        "html": html_path, "md": md_path, "figures": fig_paths, "summary": summ,
        "findings": [f.as_dict() for f in found], "findings_md": md_findings, "notes": notes,
        "paper": scenario, "compare": versus,
    }
