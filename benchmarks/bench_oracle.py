"""Wall time and cell-evaluations/s of the feasibility oracle (``jaxik.methods._oracle_dp.oracle_batch``).

    python benchmarks/bench_oracle.py                       # 512 seed_like paths x 3001 steps, default grid
    python benchmarks/bench_oracle.py --paths 32            # smaller run (extrapolate linearly in paths)
    python benchmarks/bench_oracle.py --step-cost           # relay vs gradient step, CPU-µs per traj-step
    python benchmarks/bench_oracle.py --ratio --paths 256 --baseline /work/main
                                  # issue 18's measure: oracle / relay through run_batch, one process
    python benchmarks/bench_oracle.py --profile             # the oracle kernel's time by XLA kernel (thunk)
    python benchmarks/bench_oracle.py --ik-rate             # the floor: the probe's cost a cell against the relay's

``--ratio``: the relay and the oracle through ``jaxik.run_batch`` (seed_like, default
settings, float32, every step run: no hold; host devices), warm, in interleaved rounds
of one process, median and best of each and the ratio of the medians; with
``--baseline ROOT`` also the oracle kernel alone (``oracle_batch`` sharded like the
engine) of this tree and of ROOT's ``jaxik/methods/_oracle_dp.py`` (loaded by path, on
this tree's other modules), with each one's compile time. Prints one JSON line.
Results and what was tried: benchmarks/README.md, "The oracle".

Rows (paths) are sharded over one CPU device per core with ``shard_map``; inside a device
they run one after another (``lax.map``), each with its own pruned band. "cells" is the
number of IK + indicator evaluations actually done (after pruning); "full grid" is
paths x steps x grid cells, the work without pruning. Prints one JSON line.

Measured 2026-12-16 on the shared 2-core machine (float32, seed_like, default settings,
1999 grid cells, block 128):
- 512 paths x 3001 steps: 95.9 s wall + 9.5 s compile at load average 11.4 (process CPU
  40.9 s); 3.1e8 cells evaluated of 3.07e9 (89.9 % pruned), 3.2 M cells/s wall; 365 of
  512 paths feasible.
- 32 paths x 3001 steps at load 3.5: 2.65 s wall (42 s extrapolated to 512);
  ``--batch-size 8`` 3.67 s (slower: a vmapped group costs its widest band).
- ``--step-cost`` (2048 rows x 300 steps): relay 0.55, gradient 2.75 CPU-µs per
  trajectory-step (4.9x; the issue's target is 1.5x).
- With ``--legacy-fusion`` (``XLA_FLAGS=--xla_cpu_use_fusion_emitters=false``, load 3.3-3.8):
  512 x 3001 in 31.8 s wall + 1.8 s compile (9.8 M cells/s, the same 365 feasible);
  32 paths 1.99 s; ``--step-cost`` relay 0.20, gradient 0.24 CPU-µs per step (1.19x).
  XLA CPU's new fusion emitters compile the IK's forward-mode tangent into code ~20x
  slower than the primal (two joints' tangents together: 1977 ns against 85 ns an element).
  But the flag is not free: under it tests/test_gradient.py's float64 slope check fails
  (23 of 400 poses off the central differences by up to 6e-2), so it is no fix as is.
- Phase 2 (after the faster IK/FK merge, default emitters, load 7.6): ``--step-cost``
  relay 0.456, gradient 0.937 CPU-µs per trajectory-step (2.06x; the 1.5x target is still
  open). Tried: the primal probe once plus the tangent of the scalar Φ alone (no aux):
  0.99 -> 1.01 µs (no gain, 1024 x 200 rows at load 8.4), so it was not kept.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax

jax.config.update("jax_num_cpu_devices", os.cpu_count() or 1)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.sharding import PartitionSpec as P  # noqa: E402

import jaxik  # noqa: E402
from jaxik.methods import _oracle_dp  # noqa: E402
from jaxik.paths._families import family_from_name  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--paths", type=int, default=512)
    ap.add_argument("--steps", type=int, default=3001)
    ap.add_argument("--dt", type=float, default=0.01)
    ap.add_argument("--family", default="seed_like")
    ap.add_argument("--block", type=int, default=_oracle_dp.DEFAULT_BLOCK)
    ap.add_argument("--batch-size", type=int, default=None, help="rows vmapped together inside lax.map")
    ap.add_argument("--step-cost", action="store_true", help="time the relay and gradient steps instead")
    ap.add_argument("--ratio", action="store_true", help="oracle / relay through run_batch, interleaved rounds")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--baseline", default=None, help="a checkout whose oracle kernel is timed alongside (--ratio)")
    ap.add_argument("--hold", type=float, default=None,
                    help="--ratio's rows end HOLD s after their path (the sweeps' default is 1); default: "
                         "every step run (the oracle ends at each path's end either way)")
    ap.add_argument("--profile", action="store_true", help="the kernel's time by XLA thunk, 2 paths x 600 steps")
    ap.add_argument("--ik-rate", action="store_true",
                    help="the probe (IK + indicators) per cell by kernel size, and the relay per path-step, one process")
    ap.add_argument("--legacy-fusion", action="store_true",
                    help="XLA_FLAGS=--xla_cpu_use_fusion_emitters=false (read when the backend starts)")
    args = ap.parse_args()
    if args.legacy_fusion:
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_cpu_use_fusion_emitters=false").strip()
    if args.step_cost:
        return step_cost()
    if args.ratio:
        return ratio(args.paths, args.steps, args.dt, args.rounds, args.baseline, args.hold)
    if args.profile:
        return profile()
    if args.ik_rate:
        return ik_rate(args.paths, args.steps, args.dt, args.rounds)

    devices = jax.local_devices()
    n_dev = len(devices)
    n = -(-args.paths // n_dev) * n_dev
    fam = family_from_name(args.family)
    paths = jaxik.sample_family(fam, 0, np.arange(n))
    settings = jaxik.Settings()
    table = jaxik.stack_settings([settings] * n)
    half = _oracle_dp.half_width(settings.gen.q7_dot, settings.arm.q7_max, args.dt, 1)
    mesh = jax.sharding.Mesh(np.asarray(devices), ("rows",))

    def local(p, s):
        return _oracle_dp.oracle_batch(p, s, args.steps, args.dt, half=half, block=args.block,
                                       batch_size=args.batch_size)

    fn = jax.jit(jax.shard_map(local, mesh=mesh, in_specs=(P("rows"), P("rows")), out_specs=P("rows"),
                               check_vma=False))
    t0 = time.perf_counter()
    compiled = fn.lower(paths, table).compile()
    t_compile = time.perf_counter() - t0
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    out = jax.block_until_ready(compiled(paths, table))
    wall = time.perf_counter() - t0
    cpu = time.process_time() - cpu0
    cells = float(np.sum(np.asarray(out.cells_evaluated, np.float64)))
    full = float(n) * args.steps * (2 * (half - 2) + 1)  # the clean-able cells |q7| < q7_max
    res = {
        "paths": n, "steps": args.steps, "family": args.family, "devices": n_dev, "block": args.block,
        "batch_size": args.batch_size, "grid_cells": 2 * (half - 2) + 1,
        "compile_s": round(t_compile, 2), "wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
        "cells_evaluated": cells, "full_grid_cells": full, "pruned_fraction": round(1 - cells / full, 4),
        "cells_per_s": round(cells / wall), "full_grid_cells_per_s": round(full / wall),
        "feasible": int(np.sum(np.asarray(out.feasible))),
        "wall_s_for_512": round(wall * 512 / n, 1),
        "load_avg": os.getloadavg(), "dtype": str(jnp.zeros(()).dtype), "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }
    print(json.dumps(res))


def step_cost(batch: int = 2048, steps: int = 300, repeats: int = 3):
    """Relay (3 IK) vs gradient (1 IK + its tangent) step, vmapped over rows, scanned over time."""
    from jaxik.methods import _relay as _generator
    from jaxik.methods import _gradient

    traj = jaxik.sample_paths("seed_like", 0, np.arange(batch), steps, 0.01)
    settings = jaxik.Settings()
    params = _gradient.GradientParams()
    poses = jaxik.Pose(*(jnp.swapaxes(x, 0, 1) for x in (traj.r, traj.a, traj.b)))  # time-major

    def run(kind):
        def body(st, pose):
            if kind == "relay":
                st, out = jax.vmap(lambda s, p: _generator.update(s, p, settings.arm, settings.gen, 0.01))(st, pose)
            else:
                st, out = jax.vmap(lambda s, p: _gradient.update(s, p, settings, 0.01, params))(st, pose)
            return st, out.J_total
        init = _generator.init if kind == "relay" else _gradient.init
        st0 = jax.vmap(lambda _: init(0.0, jnp.float32) if kind == "relay" else init(jnp.float32))(jnp.arange(batch))
        return jax.jit(lambda st, p: jax.lax.scan(body, st, p)[1]), st0

    res = {}
    for kind in ("relay", "gradient"):
        fn, st0 = run(kind)
        jax.block_until_ready(fn(st0, poses))
        best = (np.inf, np.inf)
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            jax.block_until_ready(fn(st0, poses))
            best = min(best, (time.perf_counter() - t0, time.process_time() - c0))
        res[kind] = {"wall_us_per_step": round(best[0] / (batch * steps) * 1e6, 4),
                     "cpu_us_per_step": round(best[1] / (batch * steps) * 1e6, 4)}
    res["gradient_over_relay_cpu"] = round(res["gradient"]["cpu_us_per_step"] / res["relay"]["cpu_us_per_step"], 2)
    res["load_avg"] = os.getloadavg()
    res["xla_flags"] = os.environ.get("XLA_FLAGS", "")
    print(json.dumps(res))


def _sharded_kernel(mod, paths, table, steps, dt, half):
    """``mod.oracle_batch`` on the host devices like the engine's kernel: (run, compile s)."""
    mesh = jax.sharding.Mesh(np.asarray(jax.local_devices()), ("rows",))
    fn = jax.jit(jax.shard_map(lambda p, s: mod.oracle_batch(p, s, steps, dt, half=half), mesh=mesh,
                               in_specs=(P("rows"), P("rows")), out_specs=P("rows"), check_vma=False))
    t0 = time.perf_counter()
    compiled = fn.lower(paths, table).compile()
    return (lambda: jax.block_until_ready(compiled(paths, table))), time.perf_counter() - t0


def ratio(n: int, steps: int, dt: float, rounds: int, baseline: str | None, hold: float | None = None):
    import importlib.util

    settings = {"relay": jaxik.Settings(), "oracle": jaxik.Settings(method="oracle")}
    cases = {k: (lambda st=st: jaxik.run_batch("seed_like", n, st, steps=steps, dt=dt, chunk_size=n, hold=hold))
             for k, st in settings.items()}
    compile_s = {}
    if baseline:
        spec = importlib.util.spec_from_file_location("baseline_oracle_dp",
                                                      os.path.join(baseline, "jaxik/methods/_oracle_dp.py"))
        base = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(base)
        paths = jax.tree.map(jnp.asarray, jaxik.sample_family(family_from_name("seed_like"), 0, np.arange(n)))
        table = jaxik.stack_settings([jaxik.Settings()] * n)
        half = _oracle_dp.half_width(0.3, 3.0, dt, 1)
        for name, mod in (("kernel", _oracle_dp), ("baseline kernel", base)):
            cases[name], compile_s[name] = _sharded_kernel(mod, paths, table, steps, dt, half)
    first = {}
    for k, fn in cases.items():
        t0 = time.perf_counter()
        fn()
        first[k] = round(time.perf_counter() - t0, 2)
    times = {k: [] for k in cases}
    for _ in range(rounds):
        for k, fn in cases.items():
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    med = {k: float(np.median(v)) for k, v in times.items()}
    print(json.dumps({
        "paths": n, "steps": steps, "hold": hold, "rounds": rounds, "devices": len(jax.local_devices()),
        "median_s": {k: round(v, 3) for k, v in med.items()},
        "best_s": {k: round(min(v), 3) for k, v in times.items()},
        "over_relay": {k: round(v / med["relay"], 1) for k, v in med.items() if k != "relay"},
        "first_call_s": first, "kernel_compile_s": {k: round(v, 2) for k, v in compile_s.items()},
        "load_avg": os.getloadavg(),
    }))


def ik_rate(n: int, steps: int, dt: float, rounds: int):
    """The floor under any exact oracle: its probe (IK and indicators, the kernel's own
    ``_probe_cells``) costs per cell, one device, 8 steps x B cells a kernel (B = 48: the
    kernel's probe blocks; up to 4096), the kernels looped inside one call, against the relay's cost per path-step through
    ``run_batch`` (``n`` seed_like paths x ``steps``, every step run, process CPU time over
    path-steps), in interleaved rounds of one process. ``cells_per_path_step`` (from one
    ``oracle_batch`` of 16 rows) times the best rate, over the relay's CPU per path-step,
    is the oracle/relay ratio its probes alone would cost."""
    from jaxik.core._program import Pose
    from jaxik.methods import _oracle_cells

    traj = jaxik.sample_paths("seed_like", 0, np.arange(16), steps, dt)
    settings = jaxik.Settings()
    S = 8
    poses = Pose(*(jnp.asarray(x[0, :S]) for x in (traj.r, traj.a, traj.b)))
    sizes = (48, 256, 1024, 4096)
    reps = {b: max(1, 400_000 // (S * b)) for b in sizes}

    def looped(p, q7):
        # ``reps`` kernels in one call (a loop whose every iteration moves the cells by
        # +0, so that XLA cannot hoist the probe out of it): no Python dispatch per kernel.
        def one(i, acc):
            q, ok, J = jax.vmap(_oracle_cells._probe_cells, in_axes=(0, None, None, None))(
                p, q7 + acc * 0, settings.arm, settings.gen)
            return acc + jnp.where(ok, J + q[0], 0).sum() * 0
        return jax.lax.fori_loop(0, reps[q7.shape[0]], one, jnp.zeros((), q7.dtype))

    at = jax.jit(looped)
    q7s = {b: jnp.linspace(-0.5, 0.5, b, dtype=jnp.float32) for b in sizes}
    for b in sizes:
        jax.block_until_ready(at(poses, q7s[b]))
    relay = lambda: jaxik.run_batch("seed_like", n, jaxik.Settings(), steps=steps, dt=dt, chunk_size=n)  # noqa: E731
    relay()
    half = _oracle_dp.half_width(settings.gen.q7_dot, settings.arm.q7_max, dt, 1)
    paths = jax.tree.map(jnp.asarray, jaxik.sample_family(family_from_name("seed_like"), 0, np.arange(16)))
    summ = jax.jit(lambda p, s: _oracle_dp.oracle_batch(p, s, steps, dt, half=half))(
        paths, jaxik.stack_settings([settings] * 16))
    # Cells whose probes the kernel computed, per step that a path ran (last_step + 1, or up to its death).
    ran = np.where(np.asarray(summ.feasible), steps, np.asarray(summ.blocking_step) + 1)
    cells = float(np.sum(np.asarray(summ.cells_evaluated)) / np.sum(ran))
    ns = {b: [] for b in sizes}
    relay_us = []
    for _ in range(rounds):
        for b in sizes:
            c0 = time.process_time()
            jax.block_until_ready(at(poses, q7s[b]))
            ns[b].append((time.process_time() - c0) / reps[b] / (S * b) * 1e9)
        c0 = time.process_time()
        relay()
        relay_us.append((time.process_time() - c0) / (n * steps) * 1e6)
    best = min(float(np.median(v)) for v in ns.values())
    r_us = float(np.median(relay_us))
    print(json.dumps({
        "probe_cpu_ns_per_cell": {f"8x{b}": round(float(np.median(v)), 1) for b, v in ns.items()},
        "relay_cpu_us_per_path_step": round(r_us, 3), "cells_per_path_step": round(cells, 1),
        "probes_alone_over_relay": round(cells * best / 1e3 / r_us, 1),
        "load_avg": os.getloadavg(), "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }))


def profile(n: int = 2, steps: int = 600):
    """The oracle kernel's time by XLA CPU thunk (jax.profiler), one device: where a step goes."""
    import collections
    import glob
    import gzip
    import tempfile

    paths = jax.tree.map(jnp.asarray, jaxik.sample_family(family_from_name("seed_like"), 0, np.arange(1, 1 + n)))
    table = jaxik.stack_settings([jaxik.Settings()] * n)
    half = _oracle_dp.half_width(0.3, 3.0, 0.01, 1)
    fn = jax.jit(lambda p, s: _oracle_dp.oracle_batch(p, s, steps, 0.01, half=half))
    jax.block_until_ready(fn(paths, table))
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d, create_perfetto_trace=True):
            jax.block_until_ready(fn(paths, table))
        events = json.load(gzip.open(glob.glob(d + "/**/*perfetto_trace.json.gz", recursive=True)[0]))
    events = events["traceEvents"] if isinstance(events, dict) else events
    total, count = collections.Counter(), collections.Counter()
    for e in events:
        if e.get("ph") == "X" and not e["name"].startswith(("while", "cond", "$", "Thunk", "Pjit", "Common", "end:",
                                                             "Threadpool")):
            total[e["name"]] += e.get("dur", 0)
            count[e["name"]] += 1
    ps = n * steps
    print(f"{n} paths x {steps} steps: {sum(count.values()) / ps:.1f} kernels and "
          f"{sum(total.values()) / ps:.1f} us of kernel time per path-step; top kernels:")
    for k, v in total.most_common(15):
        print(f"  {v / ps:7.2f} us/step  {count[k] / ps:5.2f} calls/step  {v / count[k]:6.2f} us/call  {k}")


if __name__ == "__main__":
    main()
