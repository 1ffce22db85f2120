"""The recording's layout: the blueprint (findings, the overview, side-by-side pairs, one
tab per run) and the views of one run, over the entity paths that
:mod:`jaxik.outputs._rerun_run` and :mod:`jaxik.outputs._rerun_overview` log."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import rerun.blueprint as rrb

from jaxik.engine._metrics import LEVELS
from jaxik.outputs._rerun_overview import HISTOGRAMS
from jaxik.outputs._rerun_shared import SETTING_TIMELINE, TIMELINE
from jaxik.stats._stats import RATES, REALS

NO_LEGEND = rrb.PlotLegend(visible=False)
_TEXT_LOG_COLUMNS = rrb.TextLogColumns(
    timeline_columns=[rrb.components.TimelineColumn(TIMELINE, visible=True)],
    text_log_columns=[rrb.components.TextLogColumn(k, visible=v) for k, v in (
        ("loglevel", True), ("body", True), ("entitypath", False))],
)


def _run_views(p: str, name: str, compact: bool = False, generator: bool = True) -> list:
    p = p.strip("/")
    scene = rrb.Spatial3DView(origin=f"/{p}/scene", name=f"{name}: 3D (blue: desired r*, green: drawn)")
    q = rrb.TimeSeriesView(origin=f"/{p}/q", name=f"{name}: q1..q7", plot_legend=NO_LEGEND)
    J = rrb.TimeSeriesView(origin=f"/{p}/J", name=f"{name}: J1..J6, J, J_th", plot_legend=NO_LEGEND)
    if compact:
        return [scene, q, J]
    base = rrb.TimeSeriesView(origin=f"/{p}", contents=[f"+ /{p}/base/**", f"+ /{p}/errors/**"],
                              name=f"{name}: q7, errors", plot_legend=NO_LEGEND)
    gen = rrb.TimeSeriesView(origin=f"/{p}/generator", name=f"{name}: generator's decision signals",
                             plot_legend=NO_LEGEND)
    log = rrb.TextLogView(origin=f"/{p}/events", name=f"{name}: events (jump / limit / stop)",
                          columns=_TEXT_LOG_COLUMNS)
    info = rrb.TextDocumentView(origin=f"/{p}/info", name=f"{name}: summary, events, plot key")
    return [scene, q, J, base, gen if generator else None, log, info]


def blueprint(
    run_prefixes: Sequence[str] = (),
    *,
    names: Mapping[str, str] | None = None,
    pairs: Sequence[tuple] = (),
    overview: bool = True,
    findings: bool = True,
    axis: str = "",
    generators: Sequence[str] | None = None,
) -> rrb.Blueprint:
    """The layout: findings first, the overview, side-by-side pairs, one tab per run.

    The time panel shows the ``time`` timeline when runs are logged (their plots), else
    ``setting``; the overview's first views are static bar charts, which have data on
    either, and its ``setting``-timeline plots are in a later tab named so.

    Args:
        run_prefixes: prefixes of the runs logged with :func:`jaxik.outputs._rerun_run.log_run`.
        names: optional tab titles by prefix (default: the prefix).
        pairs: ``(prefix_a, prefix_b)`` or ``(prefix_a, prefix_b, title)``, shown side by
            side (3D, q1..q7, indicators), e.g. the seed's scenario with the fixed base
            and with the relay generator: its figs. 6 and 8.
        overview: include the sweep overview tab.
        findings: include the findings tab.
        axis: what the bar charts' x positions are (:func:`jaxik.outputs._rerun_overview.axis_note`), in their titles.
        generators: the prefixes whose runs have decision signals (default: all).
    """
    names = dict(names or {})
    title = lambda p: names.get(p, p.strip("/"))  # noqa: E731
    gens = set(run_prefixes if generators is None else (g.strip("/") for g in generators))
    note = f" — {axis}" if axis else ""
    tabs: list = []
    if findings:
        tabs.append(rrb.TextDocumentView(origin="/findings", name="findings"))
    if overview:
        levels = [rrb.BarChartView(origin=f"/overview/levels/{lv}", name=f"{lv} rate by setting{note}",
                                   plot_legend=NO_LEGEND) for lv in LEVELS]
        table = rrb.TextDocumentView(origin="/overview/settings_table", name="settings, level rates with 95 % CI")
        by_setting = [rrb.BarChartView(origin=f"/overview/by_setting/{r}", name=f"{r} rate by setting{note}",
                                       plot_legend=NO_LEGEND) for r in RATES.values()]
        rates = rrb.TimeSeriesView(origin="/overview/rates", name="rates over the 'setting' timeline",
                                   contents=[f"+ /overview/rates/{r}" for r in RATES.values()], plot_legend=NO_LEGEND)
        clean = rrb.TimeSeriesView(origin="/overview/rates/clean", name="clean rate, 95 % CI", plot_legend=NO_LEGEND)
        reals = [rrb.TimeSeriesView(origin=f"/overview/{m}", name=m, plot_legend=NO_LEGEND) for m in REALS]
        hists = [rrb.BarChartView(origin=f"/overview/hist/{h}", name=f"histogram: {h} (share of each method's runs)",
                                  contents=[f"+ /overview/hist/{h}/**", f"- /overview/hist/{h}/bins"],
                                  plot_legend=rrb.PlotLegend(rrb.Corner2D.RightTop)) for h in HISTOGRAMS]
        bins = [rrb.TextDocumentView(origin=f"/overview/hist/{h}/bins", name=f"bins: {h}") for h in HISTOGRAMS]
        tabs.append(rrb.Tabs(
            rrb.Vertical(rrb.Grid(*levels, grid_columns=2), table, row_shares=[3, 2], name="success levels"),
            rrb.Grid(*by_setting, grid_columns=3, name="rates by setting"),
            rrb.Vertical(rrb.Horizontal(*hists), rrb.Horizontal(*bins), row_shares=[3, 1], name="distributions"),
            rrb.Vertical(rrb.Horizontal(rates, clean, column_shares=[2, 1]), rrb.Grid(*reals, grid_columns=3),
                         row_shares=[1, 2], name="on the 'setting' timeline (select it in the time panel)"),
            rrb.TextLogView(origin="/overview/settings", name="settings log"),
            name="overview", active_tab=0,
        ))
    for pair in pairs:
        a, b = pair[0], pair[1]
        name = pair[2] if len(pair) > 2 else f"{title(a)} vs {title(b)}"
        tabs.append(rrb.Horizontal(rrb.Vertical(*_run_views(a, title(a), compact=True), row_shares=[2, 1, 1]),
                                   rrb.Vertical(*_run_views(b, title(b), compact=True), row_shares=[2, 1, 1]),
                                   name=name))
    for p in run_prefixes:
        scene, q, J, base, gen, log, info = _run_views(p, title(p), generator=p.strip("/") in gens)
        tabs.append(rrb.Horizontal(
            rrb.Vertical(scene, log, info, row_shares=[3, 1, 2]),
            rrb.Vertical(*[v for v in (q, J, base, gen) if v is not None]),
            column_shares=[1, 1], name=title(p),
        ))
    timeline = TIMELINE if run_prefixes else SETTING_TIMELINE
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=0 if tabs else None), rrb.TimePanel(timeline=timeline),
                         collapse_panels=False)

