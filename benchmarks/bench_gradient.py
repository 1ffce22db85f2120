"""The gradient resolver's step against the relay's, in one process (issue 19 item 3).

    python benchmarks/bench_gradient.py                          # 512 seed_like paths x 3001 steps
    python benchmarks/bench_gradient.py --baseline /tmp/before   # + ROOT's gradient step, same rounds
    python benchmarks/bench_gradient.py --paths 256 --rounds 5 --dtype float64

Every case goes through ``jaxik.run_batch`` (seed_like, default settings, every step run:
``hold=None``, host devices, one chunk), warm, in interleaved rounds of one process
(relay, gradient, baseline gradient, relay, ...), so the ratios compare the same minutes
of a shared machine. ``--baseline ROOT``: ROOT's ``jaxik/methods/_gradient.py`` loaded by
path on this tree's other modules, its registry entry put in place of the gradient for
its own runs (the engine compiles a kernel per registry entry), and the same entry with
this tree's ``shared_pose`` (when ROOT's has none): the step against the engine option. Reports each case's median
and best wall time, its median process CPU time per trajectory-step, the ratios of the
medians to the relay, each case's ``n_emitted``/``completed`` sums (the runs agree), and
the load average before and after. Prints one JSON line. Results: benchmarks/README.md,
"The gradient resolver against the relay".

Measured 2026-12-18 on the shared 2-core machine (float32, 512 x 3001, 5 rounds, load
5.9-6.6, ``--baseline`` = d4f6f8e): CPU-µs per trajectory-step relay 0.295, gradient 0.393
(1.33x; wall 1.32x), the jax.jvp gradient of d4f6f8e 0.678 (2.30x; wall 2.18x), and that
one with this tree's shared pose 0.486 (1.65x; wall 1.57x).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import os
import statistics
import sys
import time

import jax

jax.config.update("jax_num_cpu_devices", os.cpu_count() or 1)

import numpy as np  # noqa: E402

import jaxik  # noqa: E402
from jaxik.core import _registry  # noqa: E402


def _baseline_methods(root: str) -> dict:
    """ROOT's gradient entry as it is, and (if this tree's Method has them) with this
    tree's engine options (``shared_pose``): the step function alone against the engine."""
    spec = importlib.util.spec_from_file_location("baseline_gradient", os.path.join(root, "jaxik/methods/_gradient.py"))
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up
    spec.loader.exec_module(mod)
    mine = _registry.get("gradient")
    # On this tree's GradientParams (the settings' params type; the fields are the same).
    out = {"baseline gradient": dataclasses.replace(mod.GRADIENT, params=mine.params)}
    if getattr(mine, "shared_pose", False) and not getattr(mod.GRADIENT, "shared_pose", False):
        out["baseline gradient, shared pose"] = dataclasses.replace(out["baseline gradient"], shared_pose=True)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--paths", type=int, default=512)
    ap.add_argument("--steps", type=int, default=3001)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--dtype", default="float32", choices=("float32", "float64"))
    ap.add_argument("--baseline", default=None, help="a checkout whose gradient step runs alongside")
    args = ap.parse_args()
    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    mine = _registry.get("gradient")
    methods = {"relay": None, "gradient": mine}
    if args.baseline:
        methods.update(_baseline_methods(args.baseline))
    settings = {"relay": jaxik.Settings(), "gradient": jaxik.Settings(method="gradient")}
    kw = dict(family="seed_like", n_paths=args.paths, seed=0, steps=args.steps, dt=0.01, dtype=args.dtype,
              chunk_size=args.paths, hold=None)

    def run(name):
        if methods[name] is not None:
            _registry._REGISTRY["gradient"] = methods[name]
        try:
            return jaxik.run_batch(settings=settings.get(name, settings["gradient"]), **kw)
        finally:
            _registry._REGISTRY["gradient"] = mine

    load0 = os.getloadavg()
    fingerprint, first = {}, {}
    for name in methods:  # compile and warm
        t0 = time.perf_counter()
        df = run(name)
        first[name] = round(time.perf_counter() - t0, 2)
        fingerprint[name] = {"n_emitted": int(df["n_emitted"].sum()), "completed": int(df["completed"].sum())}
    walls = {n: [] for n in methods}
    cpus = {n: [] for n in methods}
    for _ in range(args.rounds):
        for name in methods:
            c0, t0 = time.process_time(), time.perf_counter()
            run(name)
            walls[name].append(time.perf_counter() - t0)
            cpus[name].append(time.process_time() - c0)
    steps = args.paths * args.steps
    med = {n: statistics.median(v) for n, v in walls.items()}
    cpu = {n: statistics.median(v) / steps * 1e6 for n, v in cpus.items()}
    print(json.dumps({
        "paths": args.paths, "steps": args.steps, "rounds": args.rounds, "dtype": args.dtype,
        "devices": len(jax.local_devices()),
        "median_s": {n: round(v, 3) for n, v in med.items()},
        "best_s": {n: round(min(v), 3) for n, v in walls.items()},
        "cpu_us_per_step": {n: round(v, 4) for n, v in cpu.items()},
        "over_relay_wall": {n: round(v / med["relay"], 2) for n, v in med.items() if n != "relay"},
        "over_relay_cpu": {n: round(v / cpu["relay"], 2) for n, v in cpu.items() if n != "relay"},
        "first_call_s": first, "fingerprint": fingerprint,
        "load_avg_before": load0, "load_avg_after": os.getloadavg(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }))


if __name__ == "__main__":
    main()
