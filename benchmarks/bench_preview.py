#!/usr/bin/env python
"""The preview generator (issue 20): recall and step cost against the horizon.

    python benchmarks/bench_preview.py --cost                 # warm step cost vs the relay, 256 x 3001
    python benchmarks/bench_preview.py --recall --seeds 1 2   # recall on held-out seeds, 256 paths a family
    python benchmarks/bench_preview.py --cost --legacy-fusion # the CLI's float32 XLA flag (run_sweep.py)

``--cost``: ``jaxik.run_batch`` of ``--paths`` seed_like paths x ``--steps`` steps (float32,
``hold`` 1 s as in sweeps; ``--hold inf``: every row runs all steps) for the relay and each
preview setting of the horizon curve, in one process: a warm-up (compile) call, then the best
of ``--repeat`` calls, wall and process CPU time; the relay is timed before and after the
previews, and every ratio is to the faster of its two timings.

``--recall``: per family and seed, the oracle, the relay and every preview setting of the
curve on the same ``--paths`` paths: recall (clean among oracle-feasible), drivable recall
(drivable among ``drive_feasible``), clean rate. Oracle and relay rows are cached in
``--cache`` (they do not depend on this code). Seed 0 is the one the defaults were tuned on;
report held-out seeds.

The horizon curve: samples 0.2 s apart (``window = horizon / 0.2 s``, ``replan`` 15), from the
relay (0 s) to 4 s; the oracle sees the whole path. Cost in IK solutions per step:
``1 + window·(2·window + 1)/replan`` (the relay: at most 3). Prints one JSON line per
measurement and writes them all to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

CURVE = ((0.6, 3), (1.0, 5), (2.0, 10), (3.0, 15), (4.0, 20))  # (horizon s, window): 0.2 s apart
FAMILIES = ("seed_like", "spline", "workspace")


def _settings(jaxik, horizon, window, replan):
    from jaxik.methods._preview import PreviewParams

    return jaxik.Settings(method="preview", params=PreviewParams(horizon=horizon, window=window, replan=replan))


def _timed(fn, repeat):
    fn()  # compile
    best = (math.inf, math.inf)
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        best = min(best, (time.perf_counter() - t0, time.process_time() - c0))
    return best


def cost(args, jaxik, emit):
    hold = None if args.hold == math.inf else args.hold

    def run(st):
        return lambda: jaxik.run_batch(args.family, args.paths, st, seed=0, steps=args.steps, dt=0.01,
                                       dtype="float32", chunk_size=args.paths, hold=hold)

    relay = [_timed(run(jaxik.Settings(method="relay")), args.repeat)]
    rows = []
    for h, w in CURVE:
        st = _settings(jaxik, h, w, args.replan)
        rows.append((h, w, _timed(run(st), args.repeat)))
    relay.append(_timed(run(jaxik.Settings(method="relay")), args.repeat))
    rw, rc = min(r[0] for r in relay), min(r[1] for r in relay)
    steps = args.paths * args.steps
    emit({"kind": "cost", "method": "relay", "horizon": 0.0, "wall_s": [round(r[0], 3) for r in relay],
          "cpu_s": [round(r[1], 3) for r in relay], "ik_per_step": 3})
    for h, w, (wall, cpu) in rows:
        emit({"kind": "cost", "method": "preview", "horizon": h, "window": w, "replan": args.replan,
              "ik_per_step": round(1 + w * (2 * w + 1) / args.replan, 1), "wall_s": round(wall, 3),
              "cpu_s": round(cpu, 3), "wall_ratio": round(wall / rw, 2), "cpu_ratio": round(cpu / rc, 2),
              "cpu_us_per_nominal_step": round(cpu / steps * 1e6, 3)})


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
            runs = [("relay", 0.0, 0, ref[ref["method"] == "relay"].set_index("trajectory"))]
            for h, w in CURVE:
                st = _settings(jaxik, h, w, args.replan)
                t0 = time.perf_counter()
                df = jaxik.run_batch(fam, args.paths, st, seed=seed, steps=args.steps, dt=0.01, dtype="float32",
                                     chunk_size=args.paths, hold=1.0).set_index("trajectory")
                runs.append(("preview", h, w, df))
                print(f"# {fam} seed {seed} horizon {h}: {time.perf_counter() - t0:.0f} s", flush=True)
            for method, h, w, df in runs:
                df = df.reindex(orc.index)
                clean, drv = df["clean"].astype(bool).to_numpy(), df["drivable"].astype(bool).to_numpy()
                emit({"kind": "recall", "family": fam, "seed": seed, "paths": args.paths, "method": method,
                      "horizon": h, "window": w, "replan": args.replan if method == "preview" else None,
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
    ap.add_argument("--replan", type=int, default=15)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--hold", type=float, default=1.0)
    ap.add_argument("--cache", default="benchmarks/results/preview_reference")
    ap.add_argument("--out", default="benchmarks/results/bench_preview.json")
    ap.add_argument("--legacy-fusion", action="store_true",
                    help="XLA_FLAGS=--xla_cpu_use_fusion_emitters=false (what run_sweep.py sets for float32)")
    args = ap.parse_args()
    if args.legacy_fusion:
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_cpu_use_fusion_emitters=false").strip()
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
