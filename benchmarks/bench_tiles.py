"""Throughput of ``run_batch`` against the tile size (rows per device per kernel call).

Rows are reproducible because every kernel call has the same shape (``jaxik.engine._kernel.TILE``
rows per device, issue 10 item 10); this measures what that shape costs. One process,
2 host devices, relay, float32, ``B`` rows × ``T`` steps, every row running all steps
(``hold=None``); per tile: compile (first call), then the best of ``--repeats`` warm calls,
in wall time and in process CPU time (on a shared machine CPU time is the steadier).

    python benchmarks/bench_tiles.py [--batch 4096] [--steps 1000] [--tiles 64,256,1024,2048]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import time

import jax

jax.config.update("jax_num_cpu_devices", 2)

import jaxik  # noqa: E402
import jaxik.engine._kernel as B  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--tiles", default="64,256,1024,2048")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--hold", type=float, default=None, help="also a run with this hold (s)")
    args = ap.parse_args()
    rows = []
    print(f"load {os.getloadavg()[0]:.1f}; B={args.batch} T={args.steps}, relay f32, "
          f"{jax.local_device_count()} host devices")
    for tile in [int(x) for x in args.tiles.split(",")]:
        B.TILE = tile
        kw = dict(seed=0, steps=args.steps, dt=0.01, dtype="float32", chunk_size=args.batch, hold=args.hold)
        t0 = time.perf_counter()
        jaxik.run_batch("seed_like", 16, jaxik.Settings(), **kw)
        compile_s = time.perf_counter() - t0
        best = (float("inf"), float("inf"))
        for _ in range(args.repeats):
            c0, w0 = sum(os.times()[:2]), time.perf_counter()
            jaxik.run_batch("seed_like", args.batch, jaxik.Settings(), **kw)
            best = min(best, (time.perf_counter() - w0, sum(os.times()[:2]) - c0))
        wall, cpu = best
        n = args.batch * args.steps
        row = dict(tile=tile, wall_s=wall, cpu_s=cpu, msteps_wall=n / wall / 1e6, cpu_us_per_step=cpu / n * 1e6,
                   msteps_2cores=2 / (cpu / n * 1e6), first_call_s=compile_s, load=os.getloadavg()[0],
                   rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
        rows.append(row)
        print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()}), flush=True)


if __name__ == "__main__":
    main()
