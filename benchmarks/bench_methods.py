#!/usr/bin/env python
"""The fixed base's own kernel against the relay kernel switched off (the pre-registry
fixed base: ``GeneratorParams(enabled=False)`` through the relay's three probes).

    python benchmarks/bench_methods.py [--rows 2048] [--steps 400] [--repeat 3]

Both compute the same metrics (checked); the time is the best of ``--repeat`` runs of
``jaxik.run_batch`` after one warm-up (compile) run, on all local devices.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--rows", type=int, default=2048)
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args()
    import jax

    import jaxik

    jaxik.use_host_devices()
    cases = {
        "fixed method (one probe per step)": jaxik.Settings(method="fixed"),
        "relay kernel, enabled=False (three probes)": jaxik.Settings(
            method="relay", gen=jaxik.GeneratorParams(enabled=False)),
    }
    frames, best = {}, {}
    for name, st in cases.items():
        run = lambda: jaxik.run_batch("seed_like", args.rows, st, steps=args.steps, dt=0.01,  # noqa: E731
                                      chunk_size=args.rows)
        frames[name] = run()
        times = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            run()
            times.append(time.perf_counter() - t0)
        best[name] = min(times)
    a, b = frames.values()
    for col in ("completed", "clean", "jumps", "contour_max", "max_J1", "time_above_J1"):
        np.testing.assert_array_equal(a[col].to_numpy(), b[col].to_numpy())
    print(f"{jax.local_device_count()} {jax.default_backend()} device(s), {args.rows} rows x {args.steps} steps")
    for name, t in best.items():
        print(f"  {name:45s} {t:7.3f} s  {args.rows * args.steps / t / 1e6:6.2f} M row-steps/s")
    names = list(best)
    print(f"  speedup of the fixed method: {best[names[1]] / best[names[0]]:.2f}x")


if __name__ == "__main__":
    main()
