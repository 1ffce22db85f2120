"""The report as an output of a run (:class:`jaxik.runs._outputs.Output`): :data:`REPORT`."""

from __future__ import annotations

from jaxik.outputs import RECORDING, start_scenario

from ._build import build_report


class Report:
    """Writes ``report.html``, ``report.md`` and ``figures/`` (the same report as
    ``python -m reports DIR``), given the run's summary and the seed's scenario computed
    in the run's background thread; leaves its findings for the recording."""

    name = "report"
    files = ("report.html", "report.md")
    stage = "report.html, report.md and figures/"

    def start(self, products) -> None:
        start_scenario(products)

    def write(self, products) -> dict:
        scenario = (lambda: products.result("paper_scenario")[0][1:]) if products.has("paper_scenario") else None
        rep = build_report(products.out, summary=products.summary,
                           simulate_paper=None if products.paper else False, paper_runs=scenario)
        products.shared["findings_md"] = rep.get("findings_md")
        return rep


REPORT = Report()
# What run_sweep.py writes: the report first (its findings open the recording).
OUTPUTS = (REPORT, RECORDING)
