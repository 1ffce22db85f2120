"""Cost of the Rerun recording of a finished run folder: re-simulation, logging, file size.

    python run_sweep.py --out /tmp/default --no-recording --no-report   # a folder to record
    python benchmarks/bench_recording.py /tmp/default                   # time record() on it
    python benchmarks/bench_recording.py /tmp/default --entities 12     # + the 12 largest entities

It loads the folder's ``sweep.toml`` and ``runs.parquet`` like ``jaxik.run_sweep`` does,
re-simulates the seed's scenario (``paper_scenario``) and calls ``record()`` (the worst-K
replays, the overview and the blueprint) into ``OUT`` (default: a temporary file), twice
(the first call compiles the replays' ``simulate``; the second is what a warm process pays,
e.g. ``python -m jaxik.inspect`` after a run). Prints one JSON line: wall and process
CPU seconds per stage,
the file's size and the load average. ``--entities N`` also lists the N entities that
take the most bytes (the Arrow size of their chunks read back, uncompressed).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import tempfile
import time
from collections import Counter
from pathlib import Path


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folder", type=Path, help="a run folder with sweep.toml and runs.parquet")
    ap.add_argument("--out", type=Path, help="the .rrd to write (default: a temporary file)")
    ap.add_argument("--entities", type=int, default=0, metavar="N", help="list the N largest entities")
    args = ap.parse_args(argv)

    import pandas as pd

    import jaxik
    from jaxik.outputs._recording import record
    from jaxik.outputs._scenario import paper_scenario
    from jaxik.runs._orchestrate import load_runs

    sweep = jaxik.load_sweep(args.folder / "sweep.toml")
    runs = load_runs(args.folder)
    summary = pd.read_parquet(args.folder / "summary.parquet")
    out_dir = Path(tempfile.mkdtemp()) if args.out is None else args.out.parent
    out = args.out or out_dir / "recording.rrd"
    res: dict = {"folder": str(args.folder), "load_before": os.getloadavg()[0]}
    t0, c0 = time.perf_counter(), _cpu()
    scenario = paper_scenario(summary, dt=sweep.dt, dtype=sweep.dtype)
    res["paper_scenario_s"], res["paper_scenario_cpu_s"] = time.perf_counter() - t0, _cpu() - c0
    for name in ("record_cold", "record_warm"):
        t0, c0 = time.perf_counter(), _cpu()
        path = record(out_dir, sweep, runs, summary, "# Findings\n", paper_runs=scenario) if args.out is None \
            else _record_to(out, sweep, runs, summary, scenario)
        res[name + "_s"], res[name + "_cpu_s"] = time.perf_counter() - t0, _cpu() - c0
    res["bytes"] = Path(path).stat().st_size
    res["MB"] = round(res["bytes"] / 1e6, 2)
    res["load_after"] = os.getloadavg()[0]
    if args.entities:
        from rerun.chunk import RrdReader

        size = Counter()
        for chunk in RrdReader(path).stream():
            size[chunk.entity_path] += chunk.to_record_batch().nbytes
        res["largest_entities_MB"] = {k: round(v / 1e6, 2) for k, v in size.most_common(args.entities)}
        res["arrow_total_MB"] = round(sum(size.values()) / 1e6, 2)
    print(json.dumps(res))
    return 0


def _record_to(out: Path, sweep, runs, summary, scenario):
    from jaxik.outputs._recording import record

    path = record(out.parent, sweep, runs, summary, "# Findings\n", paper_runs=scenario)
    return path if path == out else Path(path).replace(out)


if __name__ == "__main__":
    raise SystemExit(main())
