"""The outputs a run writes after its summary: the Rerun recording (:data:`RECORDING`), the
seed's scenario, and ``inspect``'s replay of one row. The report lives in ``reports``
(``reports.REPORT``); ``run_sweep.py`` composes both (``reports.OUTPUTS``)."""

from jaxik.outputs._recording import RECORDING, Recording, record, recording_replays, start_scenario
from jaxik.outputs._scenario import paper_scenario

__all__ = ["RECORDING", "Recording", "paper_scenario", "record", "recording_replays", "start_scenario"]
