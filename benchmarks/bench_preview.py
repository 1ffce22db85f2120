#!/usr/bin/env python
"""The preview generator (issue 20): recall and step cost against the horizon.

    python benchmarks/bench_preview.py --cost                 # warm cost vs the relay, 256 x 3001, the curve
    python benchmarks/bench_preview.py --cost --cases 4,4,8 4,10,5,30    # chosen settings only
    python benchmarks/bench_preview.py --recall --seeds 11 12 # recall on held-out seeds, 256 paths a family

``--cost``: ``jaxik.run_batch`` of ``--paths`` seed_like paths x ``--steps`` steps (float32,
``hold`` 1 s as in sweeps; ``--hold inf``: every row runs all steps) for the relay and each
preview case, in one process: a warm-up (compile) call of each, then ``--repeat`` interleaved
rounds (the relay, then every case), wall and process CPU time; each ratio is of the medians
(as ``bench_step.py --ratio``). Record the load average beside it: the machine is shared.

``--recall``: per family and seed, the oracle, the relay and every preview case on the same
``--paths`` paths: recall (clean among oracle-feasible), drivable recall (drivable among
``drive_feasible``), clean rate. Oracle and relay rows are cached in ``--cache`` (they do not
depend on this code). The defaults were tuned on seeds 0, 1 and 2; report held-out seeds.

The horizon curve (``CURVE``): near samples 0.2 s apart, far ones 0.4 s, ``replan`` 15, from
the relay (0 s) to 8 s; the oracle sees the whole path. Cost in IK solutions per step:
:func:`jaxik.methods._preview.ik_per_step` (the relay: at most 3). Prints one JSON line per
measurement and writes them all to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

# The horizon curve, "horizon,window,far[,replan]": near samples 0.2 s apart, far ones 0.4 s (3 s:
# 0.19 and 0.38 s; with far samples the window must be even).
CURVE = ("0.6,3,0", "1,5,0", "2,10,0", "3,10,3", "4,4,8", "4,10,5", "6,10,10", "8,10,15")
FAMILIES = ("seed_like", "spline", "workspace")


def _case(jaxik, spec):
    """``"h,window,far[,replan]"`` (or ``"oracle"``: the whole path) -> (name, Settings)."""
    from jaxik.methods._preview import PreviewParams

    if spec == "oracle":
        return "oracle", jaxik.Settings(method="oracle")
    parts = spec.split(",")
    h, w, f = float(parts[0]), int(parts[1]), int(parts[2])
    r = int(parts[3]) if len(parts) > 3 else 15
    return (f"preview h={h:g} window={w} far={f} replan={r}",
            jaxik.Settings(method="preview", params=PreviewParams(horizon=h, window=w, far=f, replan=r)))


def cost(args, jaxik, emit):
    """Warm run_batch time of the relay and each preview case, in ONE process, interleaved
    (``--repeat`` rounds of: the relay, then every case), as bench_step.py --ratio does: each
    ratio is of the medians of runs of the same minutes on the shared machine."""
    import statistics

    from jaxik.methods._preview import ik_per_step

    hold = None if args.hold == math.inf else args.hold
    cases = [("relay", jaxik.Settings(method="relay"))] + [_case(jaxik, c) for c in args.cases]

    def run(st):
        return jaxik.run_batch(args.family, args.paths, st, seed=0, steps=args.steps, dt=0.01,
                               dtype="float32", chunk_size=args.paths, hold=hold)

    for _, st in cases:  # compile
        run(st)
    walls = {n: [] for n, _ in cases}
    cpus = {n: [] for n, _ in cases}
    for _ in range(args.repeat):
        for name, st in cases:
            t0, c0 = time.perf_counter(), time.process_time()
            run(st)
            walls[name].append(time.perf_counter() - t0)
            cpus[name].append(time.process_time() - c0)
    rw, rc = statistics.median(walls["relay"]), statistics.median(cpus["relay"])
    steps = args.paths * args.steps
    for name, st in cases:
        w, c = statistics.median(walls[name]), statistics.median(cpus[name])
        rec = {"kind": "cost", "case": name, "method": st.method, "wall_s": [round(x, 3) for x in walls[name]],
               "cpu_s": [round(x, 3) for x in cpus[name]], "wall_ratio": round(w / rw, 2),
               "cpu_ratio": round(c / rc, 2), "cpu_us_per_nominal_step": round(c / steps * 1e6, 3)}
        if st.method == "preview":
            p = st.params
            rec.update(horizon=p.horizon, window=p.window, far=p.far, replan=p.replan,
                       ik_per_step=round(ik_per_step(p.window, p.far, p.replan), 1))
        elif st.method == "relay":
            rec.update(horizon=0.0, ik_per_step=3)
        emit(rec)


def _reference(jaxik, pd, family, seed, n, steps, cache: Path):
    """Oracle and relay rows of (family, seed), from the cache or computed (and cached)."""
    f = cache / f"{family}_s{seed}_n{n}_T{steps}.parquet"
    if f.is_file():
        return pd.read_parquet(f)
    df = jaxik.run_batch(family, n, [jaxik.Settings(method="relay"), jaxik.Settings(method="oracle")], seed=seed,
                         steps=steps, dt=0.01, dtype="float32", chunk_size=2 * n, hold=1.0)
    cache.mkdir(parents=True, exist_ok=True)
    df.to_parquet(f)
    return df


def recall(args, jaxik, emit):
    import numpy as np
    import pandas as pd

    for seed in args.seeds:
        for fam in args.families:
            ref = _reference(jaxik, pd, fam, seed, args.paths, args.steps, Path(args.cache))
            orc = ref[ref["method"] == "oracle"].set_index("trajectory")
            feas = orc["feasible"].astype(float).to_numpy() == 1
            drive = orc["drive_feasible"].astype(float).to_numpy() == 1
            runs = [("relay", None, ref[ref["method"] == "relay"].set_index("trajectory"))]
            for spec in [c for c in args.cases if c != "oracle"]:  # the oracle's rows are the reference
                _, st = _case(jaxik, spec)
                t0 = time.perf_counter()
                df = jaxik.run_batch(fam, args.paths, st, seed=seed, steps=args.steps, dt=0.01, dtype="float32",
                                     chunk_size=args.paths, hold=1.0).set_index("trajectory")
                runs.append(("preview", st.params, df))
                print(f"# {fam} seed {seed} {spec}: {time.perf_counter() - t0:.0f} s", flush=True)
            for method, p, df in runs:
                df = df.reindex(orc.index)
                clean, drv = df["clean"].astype(bool).to_numpy(), df["drivable"].astype(bool).to_numpy()
                emit({"kind": "recall", "family": fam, "seed": seed, "paths": args.paths, "method": method,
                      "horizon": p.horizon if p else 0.0, "window": p.window if p else 0, "far": p.far if p else 0,
                      "replan": p.replan if p else None,
                      "feasible": int(feas.sum()), "drive_feasible": int(drive.sum()),
                      "recall": [int((clean & feas).sum()), int(feas.sum())],
                      "drivable_recall": [int((drv & drive).sum()), int(drive.sum())],
                      "clean": int(clean.sum()), "clean_infeasible": int((clean & ~feas).sum()),
                      "recall_rate": round(float((clean & feas).sum() / max(feas.sum(), 1)), 4),
                      "drivable_recall_rate": round(float((drv & drive).sum() / max(drive.sum(), 1)), 4)})


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cost", action="store_true")
    ap.add_argument("--recall", action="store_true")
    ap.add_argument("--paths", type=int, default=256)
    ap.add_argument("--steps", type=int, default=3001)
    ap.add_argument("--family", default="seed_like", help="--cost: the family timed")
    ap.add_argument("--families", nargs="+", default=list(FAMILIES))
    ap.add_argument("--seeds", type=int, nargs="+", default=[1])
    ap.add_argument("--cases", nargs="+", default=list(CURVE),
                    help='preview settings "horizon,window,far[,replan]" (default: the horizon curve)')
    ap.add_argument("--repeat", type=int, default=3, help="--cost: interleaved rounds")
    ap.add_argument("--hold", type=float, default=1.0)
    ap.add_argument("--cache", default="benchmarks/results/preview_reference")
    ap.add_argument("--out", default="benchmarks/results/bench_preview.json")
    args = ap.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's jaxik, not an installed one
    import jaxik

    jaxik.use_host_devices()
    found = []

    def emit(rec):
        rec.update(load_avg=[round(x, 1) for x in os.getloadavg()], xla_flags=os.environ.get("XLA_FLAGS", ""))
        print(json.dumps(rec), flush=True)
        found.append(rec)

    if args.cost:
        cost(args, jaxik, emit)
    if args.recall:
        recall(args, jaxik, emit)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(json.dumps(r) for r in found) + "\n")


if __name__ == "__main__":
    main()
