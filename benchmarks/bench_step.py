"""Throughput of the per-step pipeline: trajectory-steps per second, compile time, memory.

One step of one (trajectory, setting) row = 3 IK solutions + indicators + the relay
decision + the metric/drive update (with one FK) + evaluating the path at s = min(v t, L).
Every configuration runs in its own subprocess, so its compile time and peak resident
memory (``ru_maxrss``) are its own, and the host device count can differ per run.

    python benchmarks/bench_step.py                  # main table (B=4096, T=3000)
    python benchmarks/bench_step.py --layouts        # + layout / unroll / sharding / math variants
    python benchmarks/bench_step.py --profile        # + kernel time by stage, top fused kernels
    python benchmarks/bench_step.py --baseline ../main   # every row also with another checkout's jaxik
    python benchmarks/bench_step.py --device gpu     # on the GPUs, 10^4..10^6 rows per device
    python benchmarks/bench_step.py --quick          # smoke run, small sizes
    python benchmarks/bench_step.py --batch 1024 --steps 500 --numpy-steps 50

Results: a table on stdout and ``benchmarks/results/bench_step.json``. Throughput is
measured on wall-clock time (best of the repeats); ``cpu_s`` is the process CPU time of
that run, which shows how much of the machine the run got (the load average at the start
is recorded too: numbers from a busy machine are pessimistic).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
DT = 0.01
SEED = 0


# ====================================================================== worker side
def _setup_jax(cfg):
    """Configure JAX before its backends start (device count must precede any use)."""
    import jax

    if cfg.get("platform") == "gpu":
        jax.config.update("jax_platforms", "cuda")
    else:
        jax.config.update("jax_platforms", "cpu")
        jax.config.update("jax_num_cpu_devices", int(cfg.get("devices", 1)))
    if cfg.get("dtype") == "float64":
        jax.config.update("jax_enable_x64", True)
    return jax


def _patch_fast_trig():
    """Experiment: route jnp.sin/cos/hypot/arcsin/arccos/arctan2 and ``wrap`` of the core
    modules through jaxik.core._fastmath (float32 polynomials; exact for float64)."""
    import types

    import jax.numpy as jnp

    import jaxik.core._indicators as I
    import jaxik.core._kinematics as K
    import jaxik.engine._metrics as M
    import jaxik.paths._geometry as P
    from jaxik.core import _fastmath as fm

    class FastJnp(types.ModuleType):
        def __getattr__(self, name):
            return getattr(jnp, name)

    proxy = FastJnp("jnp_fast")
    proxy.sin, proxy.cos, proxy.hypot = fm.sin, fm.cos, fm.hypot
    proxy.arcsin, proxy.arccos, proxy.arctan2 = fm.arcsin, fm.arccos, fm.atan2
    for mod in (I, K, M, P):
        mod.jnp = proxy
    K.wrap = fm.wrap


def _patch_exact_math():
    """Experiment: the float32 IK with XLA's own atan2/acos/asin (no fast math)."""
    import jax.numpy as jnp

    from jaxik.core import _fastmath as fm

    fm.atan2, fm.arccos, fm.arcsin = jnp.arctan2, jnp.arccos, jnp.arcsin


def _pair_run_batch_minor(method, paths, settings, steps, dt, unroll, hold=None, static=()):
    """Prototype of ``jaxik.engine._kernel._pair_run`` (same signature and result) with the
    batch axis *last* in the carry and the settings (``vmap(..., in_axes=-1, out_axes=-1)``):
    a per-joint leaf is ``(6, B)``, not ``(B, 6)``, so no array of the loop has a size-6/7
    minor axis. The per-sample code is unchanged; a step method only, every row runs all
    ``steps`` (no ``hold``, no early end, no skipped J± probes)."""
    import jax
    import jax.numpy as jnp

    from jaxik.engine import _step
    from jaxik.core._params import cast_floats
    from jaxik.paths._geometry import arc_length_at, evaluate

    dtype = paths.orientation.a0.dtype
    settings = cast_floats(settings, dtype)
    dt = jnp.asarray(dt, dtype)
    batch = paths.orientation.angle.shape[0]
    last = lambda t: jax.tree.map(lambda x: jnp.moveaxis(x, 0, -1), t)  # noqa: E731
    st_t, paths_t = last(settings), last(paths)
    carry0 = jax.vmap(lambda _: _step.init(dtype, 0.0, method), out_axes=-1)(jnp.arange(batch))

    def one(carry, path, st, k, t):
        s = arc_length_at(path, t, st.tool_speed)
        carry, _, _ = _step.step(carry, evaluate(path, s), s, t, k, st, dt, method)
        return carry

    def body(carry, k):
        t = k.astype(dtype) * dt
        return jax.vmap(one, in_axes=(-1, -1, -1, None, None), out_axes=-1)(carry, paths_t, st_t, k, t), None

    carry, _ = jax.lax.scan(body, carry0, jnp.arange(steps, dtype=jnp.int32), unroll=unroll)
    t_end = jnp.asarray(steps - 1, dtype) * dt
    s_end = jax.vmap(lambda p, v: arc_length_at(p, t_end, v))(paths, settings.tool_speed)
    m = jax.vmap(lambda c, se, st: _step.finish(c, se, t_end, dt, st), in_axes=(-1, 0, -1))(carry, s_end, st_t)
    return m, jax.vmap(lambda c: _step.extras(c, method), in_axes=-1)(carry)


def _patch_batch_minor():
    """Experiment: the batch kernel with ``_pair_run_batch_minor`` (``pair_metrics``, hence
    ``jaxik.batch_metrics``, and the chunk runner of ``run_batch`` look it up when they trace)."""
    import jaxik.engine._kernel as Bt

    Bt._pair_run = _pair_run_batch_minor
    Bt._chunk_runner.cache_clear()


# skip_probes and ori_asin landed in jaxik (engine/_kernel._pair_run, engine/_metrics.update): measure them
# with --baseline against a checkout from before (benchmarks/README.md).
PATCHES = {"batch_minor": _patch_batch_minor, "fast_trig": _patch_fast_trig,
           "exact_math": _patch_exact_math}


def _batch(jax, B, dtype):
    """B seed_like paths (ids 0..B-1, seed 0) and B copies of the default settings."""
    import numpy as np

    import jaxik
    from jaxik.core._params import cast_floats

    paths = jaxik.sample_family(jaxik.SeedLike(), SEED, np.arange(B), dtype)
    one = jaxik.Settings()
    settings = jax.tree.map(lambda x: np.broadcast_to(np.asarray(x), (B,) + np.shape(x)).copy(), one)
    return paths, cast_floats(settings, dtype)


def _fingerprint(m):
    import numpy as np

    return {
        "n_emitted": int(np.sum(np.asarray(m.n_emitted))),
        "completed": int(np.sum(np.asarray(m.completed))),
        "jumps": int(np.sum(np.asarray(m.jumps))),
    }


def _timed(fn, args, reps):
    """Best wall time of ``reps`` runs (and that run's CPU time) of a compiled function."""
    import jax

    best = None
    out = None
    for _ in range(reps):
        c0, t0 = time.process_time(), time.perf_counter()
        out = fn(*args)
        jax.block_until_ready(out)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        if best is None or wall < best[0]:
            best = (wall, cpu)
        if wall > 30:  # one long run is measurement enough
            break
    return best[0], best[1], out


def _local_kernel(jax, B, T, dtype, unroll, layout, shard):
    """The engine's structure written out here: jit(scan(vmap(step))) or jit(vmap(scan(step)))."""
    import jax.numpy as jnp

    import jaxik
    from jaxik.engine import _step
    from jaxik.paths._geometry import arc_length_at, evaluate

    dt = DT
    method = jaxik.methods.get(jaxik.Settings().method)  # the settings of _batch: the default

    def one(carry, path, st, k, t):
        s = arc_length_at(path, t, st.tool_speed)
        carry, _, _ = _step.step(carry, evaluate(path, s), s, t, k, st, jnp.asarray(dt, dtype), method)
        return carry

    def finish(carry, path, st):
        t_end = jnp.asarray(T - 1, dtype) * dt
        return _step.finish(carry, arc_length_at(path, t_end, st.tool_speed), t_end, jnp.asarray(dt, dtype), st)

    def scan_vmap(paths, settings):
        n = paths.orientation.angle.shape[0]
        carry0 = jax.vmap(lambda _: _step.init(dtype, 0.0, method))(jnp.arange(n))

        def body(carry, k):
            t = k.astype(dtype) * dt
            return jax.vmap(one, in_axes=(0, 0, 0, None, None))(carry, paths, settings, k, t), None

        carry, _ = jax.lax.scan(body, carry0, jnp.arange(T, dtype=jnp.int32), unroll=unroll)
        return jax.vmap(finish)(carry, paths, settings)

    def vmap_scan(paths, settings):
        def row(path, st):
            def body(carry, k):
                return one(carry, path, st, k, k.astype(dtype) * dt), None

            carry, _ = jax.lax.scan(body, _step.init(dtype, 0.0, method), jnp.arange(T, dtype=jnp.int32),
                                   unroll=unroll)
            return finish(carry, path, st)

        return jax.vmap(row)(paths, settings)

    fn = {"scan_vmap": scan_vmap, "vmap_scan": vmap_scan}[layout]
    if not shard:
        return jax.jit(fn), None
    from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
    import numpy as np

    mesh = Mesh(np.asarray(jax.devices()), ("rows",))
    sharded = jax.shard_map(fn, mesh=mesh, in_specs=(P("rows"), P("rows")), out_specs=P("rows"), check_vma=False)
    return jax.jit(sharded), NamedSharding(mesh, P("rows"))


def _run_step_kernel(cfg):
    """kind = engine | local: compile, run, measure."""
    jax = _setup_jax(cfg)
    for p in cfg.get("patches", []):
        PATCHES[p]()
    import jax.numpy as jnp

    import jaxik

    dtype = jnp.dtype(cfg["dtype"])
    B, T = cfg["B"], cfg["T"]
    paths, settings = _batch(jax, B, dtype)
    if cfg["kind"] == "engine":
        unroll = cfg.get("unroll")
        kw = {} if unroll is None else {"unroll": unroll}
        fn = jax.jit(lambda p, s: jaxik.batch_metrics(p, s, T, DT, **kw))
        sharding = None
    else:
        fn, sharding = _local_kernel(jax, B, T, dtype, cfg["unroll"], cfg["layout"], cfg.get("shard", False))
    if sharding is not None:
        paths, settings = jax.device_put((paths, settings), sharding)
    t0 = time.perf_counter()
    compiled = fn.lower(paths, settings).compile()
    compile_s = time.perf_counter() - t0
    wall, cpu, m = _timed(compiled, (paths, settings), cfg.get("reps", 2))
    return dict(compile_s=compile_s, run_s=wall, cpu_s=cpu, steps_per_s=B * T / wall, fingerprint=_fingerprint(m),
                fusions=_fusions(compiled), device=_device_name(jax))


def _fusions(compiled):
    """Fused kernels in the optimized HLO (nearly all of them run once per time step)."""
    return compiled.as_text().count(" fusion(")


def _device_name(jax):
    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', '?')} x{jax.device_count()}"


def _run_run_batch(cfg):
    """kind = run_batch: the product entry point (drawn families, shard_map, DataFrame)."""
    jax = _setup_jax(cfg)
    for p in cfg.get("patches", []):
        PATCHES[p]()
    import jaxik

    B, T = cfg["B"], cfg["T"]
    kw = dict(family="seed_like", n_paths=B, seed=SEED, steps=T, dt=DT, dtype=cfg["dtype"], chunk_size=B)
    t0 = time.perf_counter()
    jaxik.run_batch(**kw)
    first = time.perf_counter() - t0
    wall = None
    for _ in range(cfg.get("reps", 2)):  # best warm run: the machine may be shared
        c0, t0 = time.process_time(), time.perf_counter()
        df = jaxik.run_batch(**kw)
        w, c = time.perf_counter() - t0, time.process_time() - c0
        if wall is None or w < wall:
            wall, cpu = w, c
    return dict(compile_s=max(first - wall, 0.0), run_s=wall, cpu_s=cpu, steps_per_s=B * T / wall,
                fingerprint={"n_emitted": int(df["n_emitted"].sum()), "completed": int(df["completed"].sum())},
                devices_seen=jax.local_device_count(), device=_device_name(jax))


def _run_numpy(cfg):
    """kind = numpy: the vectorized NumPy reference (Python loop over time)."""
    jax = _setup_jax(dict(cfg, dtype="float64"))
    import jax.numpy as jnp
    import numpy as np

    from jaxik.testing import reference_batch

    B, T = cfg["B"], cfg["T"]
    paths, settings = _batch(jax, B, jnp.float64)
    paths, settings = jax.tree.map(np.asarray, (paths, settings))
    c0, t0 = time.process_time(), time.perf_counter()
    out = reference_batch(paths, settings, T, DT)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return dict(compile_s=0.0, run_s=wall, cpu_s=cpu, steps_per_s=B * T / wall,
                fingerprint={"n_emitted": int(out["n_emitted"].sum()), "completed": int(out["completed"].sum())})


def _domain_poses(n, seed=1):
    """Configurations of the branch domain (docs/method.md, "Inverse kinematics") and their poses (float64 NumPy)."""
    import numpy as np

    from jaxik.testing import _rot_x, _rot_y, _rot_z
    from jaxik.testing import fk as ref_fk

    rng = np.random.default_rng(seed)
    q2 = rng.uniform(-np.pi / 2, np.pi / 2, 2 * n)
    q3 = rng.uniform(-np.pi, 0, 2 * n)
    keep = np.flatnonzero(0.7 * np.cos(q2) + 0.7 * np.cos(q2 + q3) > 0)[:n]
    q = np.stack([rng.uniform(-np.pi, np.pi, 2 * n), q2, q3, *rng.uniform(-np.pi, np.pi, (3, 2 * n))], 1)[keep]
    q7 = rng.uniform(-1, 1, len(q))
    ones = np.ones(len(q))
    r, a = ref_fk(q, q7, 0.4 * ones, 0.7 * ones, 0.7 * ones, 0.1 * ones)
    # b = the final local z axis of the same chain (the reference FK returns r, a only).
    R = _rot_z(q[:, 0]) @ _rot_x(q[:, 1]) @ _rot_x(q[:, 2]) @ _rot_y(q[:, 3]) @ _rot_z(q[:, 4]) @ _rot_y(q[:, 5])
    return r, a, R[:, :, 2], q7


def _run_ik(cfg):
    """kind = ik: raw IK solutions per second, jit(vmap(ik)) on N poses (or NumPy)."""
    jax = _setup_jax(cfg)
    for p in cfg.get("patches", []):
        PATCHES[p]()
    import jax.numpy as jnp

    import jaxik

    n = cfg["N"]
    r, a, b, q7 = _domain_poses(n)
    if cfg.get("numpy"):
        from jaxik.testing import ik as ref_ik

        best = 1e9
        for _ in range(3):
            c0, t0 = time.process_time(), time.perf_counter()
            ref_ik(tuple(r.T), tuple(a.T), tuple(b.T), q7, 0.4, 0.7, 0.7, 0.1)
            wall = time.perf_counter() - t0
            if wall < best:
                best, cpu = wall, time.process_time() - c0
        return dict(compile_s=0.0, run_s=best, cpu_s=cpu, ik_per_s=n / best)
    dtype = jnp.dtype(cfg["dtype"])
    arm = jaxik.ArmParams()
    args = tuple(jnp.asarray(x, dtype) for x in (r, a, b, q7))
    fn = jax.vmap(lambda r, a, b, q7: jaxik.ik(r, a, b, q7, arm))
    if jax.device_count() > 1:  # one shard of the poses per device (host devices = cores)
        import numpy as np
        from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

        mesh = Mesh(np.asarray(jax.devices()), ("rows",))
        fn = jax.shard_map(fn, mesh=mesh, in_specs=P("rows"), out_specs=P("rows"), check_vma=False)
        args = jax.device_put(args, NamedSharding(mesh, P("rows")))
    fn = jax.jit(fn)
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    wall, cpu, _ = _timed(compiled, args, 5)
    return dict(compile_s=compile_s, run_s=wall, cpu_s=cpu, ik_per_s=n / wall, fusions=_fusions(compiled),
                device=_device_name(jax))


def _run_prims(cfg):
    """kind = prims: fast float32 functions vs jnp (XLA) vs NumPy on 10^7 elements."""
    jax = _setup_jax(cfg)
    import jax.numpy as jnp
    import numpy as np

    from jaxik.core import _fastmath as fm

    n = cfg["N"]
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, n).astype(np.float32)
    y = rng.uniform(-1, 1, n).astype(np.float32)
    ang = rng.uniform(-10, 10, n).astype(np.float32)
    xj, yj, aj = jnp.asarray(x), jnp.asarray(y), jnp.asarray(ang)
    table = {}
    cases = {
        "atan2": (fm.atan2, jnp.arctan2, np.arctan2, (yj, xj), (y, x)),
        "arccos": (fm.arccos, jnp.arccos, np.arccos, (xj,), (x,)),
        "arcsin": (fm.arcsin, jnp.arcsin, np.arcsin, (xj,), (x,)),
        "sin": (fm.sin, jnp.sin, np.sin, (aj,), (ang,)),
        "cos": (fm.cos, jnp.cos, np.cos, (aj,), (ang,)),
        "wrap": (fm.wrap, lambda v: np.pi - jnp.remainder(np.pi - v, 2 * np.pi),
                 lambda v: np.pi - np.mod(np.pi - v, 2 * np.pi), (aj,), (ang,)),
        "hypot": (fm.hypot, jnp.hypot, np.hypot, (yj, xj), (y, x)),
    }

    def rate(f, args, jit=True):
        g = jax.jit(f) if jit else f
        jax.block_until_ready(g(*args))
        best = 1e9
        for _ in range(3):
            t0 = time.perf_counter()
            jax.block_until_ready(g(*args))
            best = min(best, time.perf_counter() - t0)
        return n / best / 1e9

    for name, (fast, exact, ref, jargs, nargs) in cases.items():
        table[name] = {"fast_f32": rate(fast, jargs), "jnp_f32": rate(exact, jargs), "numpy_f32": rate(ref, nargs, jit=False)}
    return dict(gelem_per_s=table)


def _run_profile(cfg):
    """kind = profile: time per fused kernel of the engine (jax.profiler), with its op mix."""
    import collections
    import glob
    import re
    import shutil
    import tempfile

    jax = _setup_jax(cfg)
    for p in cfg.get("patches", []):
        PATCHES[p]()
    _scope_stages(jax)
    import jax.numpy as jnp

    import jaxik

    dtype = jnp.dtype(cfg["dtype"])
    B, T = cfg["B"], cfg["T"]
    paths, settings = _batch(jax, B, dtype)
    if cfg.get("layout"):
        fn, _ = _local_kernel(jax, B, T, dtype, cfg.get("unroll", 1), cfg["layout"], False)
    else:
        fn = jax.jit(lambda p, s: jaxik.batch_metrics(p, s, T, DT, unroll=1))
    compiled = fn.lower(paths, settings).compile()
    jax.block_until_ready(compiled(paths, settings))
    hlo = compiled.as_text()
    tmp = tempfile.mkdtemp()
    try:
        with jax.profiler.trace(tmp):
            jax.block_until_ready(compiled(paths, settings))
        pb = glob.glob(f"{tmp}/**/*.xplane.pb", recursive=True)[0]
        data = jax.profiler.ProfileData.from_file(pb)
    finally:
        pass
    total = collections.Counter()
    for plane in data.planes:
        for line in plane.lines:
            if not line.name.startswith("tf_XLA"):
                continue
            for ev in line.events:
                # while/cond regions contain the kernels they run: counting both would double them
                if "ThunkExecutor" in ev.name or ev.name.startswith(("while", "cond")):
                    continue
                total[ev.name] += ev.duration_ns
    shutil.rmtree(tmp, ignore_errors=True)
    calls = dict(re.findall(r"%(\S+) = \S+ fusion\([^\n]*calls=%([^,\s]+)", hlo))
    comps = {m.group(1): m.group(2) for m in re.finditer(r"\n%(\S+) \([^\n]*\{\n(.*?)\n\}", hlo, re.S)}
    # Time by stage: each kernel's time split over the stages (named scopes) of its ops.
    by_stage = collections.Counter()
    for name, ns in total.items():
        body = comps.get(calls.get(name, ""), "")
        names = re.findall(r'op_name="([^"]+)"', body)
        # a scope appears as ".../ik_probe/..." or, under vmap, ".../vmap(ik_probe)/..."
        tags = [next((st for st in STAGES if re.search(rf"[/(]{st}([/)]|$)", n)), "other") for n in names]
        if not tags:
            by_stage["copies, loop control" if not name.startswith("end:") else "other"] += ns
            continue
        for tag, k in collections.Counter(tags).items():
            by_stage[tag] += ns * k / len(tags)
    kernels = []
    for name, ns in total.most_common(cfg.get("top", 25)):
        body = comps.get(calls.get(name, ""), "")
        ops = collections.Counter(re.sub(r".*/", "", o) for o in re.findall(r'op_name="([^"]+)"', body))
        shape = (re.findall(r"ROOT %\S+ = (\S+)", body) or ["?"])[0]
        kernels.append(dict(kernel=name, us_per_step=ns / 1e3 / T, shape=shape, ops=dict(ops.most_common(6))))
    return dict(kernel_us_per_step=sum(total.values()) / 1e3 / T, kernels=kernels, n_kernels=len(total),
                stage_us_per_step={k: v / 1e3 / T for k, v in by_stage.most_common()})


# Stages of a step, as named scopes in the profiled program (_scope_stages).
STAGES = ("drive_fk", "ik_probe", "indicators", "relay_decision", "metric_update", "path_eval")


def _scope_stages(jax):
    """Wrap each stage of the step in a ``jax.named_scope`` so that the optimized HLO's
    op names say which stage an op came from (profile only; numerics unchanged)."""
    import functools

    import jaxik.core._program as Pr
    import jaxik.engine._kernel as Bt
    import jaxik.engine._metrics as M
    import jaxik.methods._relay as G
    import jaxik.paths._geometry as Pa

    def scoped(fn, tag):
        @functools.wraps(fn)
        def g(*a, **k):
            with jax.named_scope(tag):
                return fn(*a, **k)

        return g

    # probe (jaxik.core._program) looks ik, indicators and combine up when it traces, the
    # relay's stages look decide up, and _step calls metrics.update through the module.
    Pr.ik = scoped(Pr.ik, "ik_probe")
    Pr.indicators = scoped(Pr.indicators, "indicators")
    Pr.combine = scoped(Pr.combine, "indicators")
    G.decide = scoped(G.decide, "relay_decision")
    M.fk = scoped(M.fk, "drive_fk")
    M.update = scoped(M.update, "metric_update")
    Pa.evaluate = scoped(Pa.evaluate, "path_eval")
    Bt.evaluate = Pa.evaluate


WORKERS = {"engine": _run_step_kernel, "local": _run_step_kernel, "run_batch": _run_run_batch,
           "numpy": _run_numpy, "ik": _run_ik, "prims": _run_prims, "profile": _run_profile}


def worker_main(cfg):
    out = WORKERS[cfg["kind"]](cfg)
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print("RESULT " + json.dumps(out), flush=True)


# ====================================================================== driver side
def run_config(cfg, timeout):
    env = dict(os.environ)
    # cfg["root"]: the source tree whose jaxik this row measures (--baseline); this
    # checkout's by default. The worker code itself is always this file.
    root = cfg.get("root", str(ROOT))
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    t0 = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, __file__, "--worker", json.dumps(cfg)], capture_output=True,
                              text=True, timeout=timeout, env=env, cwd=root)
    except subprocess.TimeoutExpired:
        return dict(cfg, error=f"timeout after {timeout} s")
    res = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    if proc.returncode != 0 or not res:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
        return dict(cfg, error=" | ".join(tail) or f"exit {proc.returncode}")
    out = dict(cfg, **json.loads(res[-1][7:]))
    out["process_s"] = time.perf_counter() - t0
    if out.get("steps_per_s") and out.get("cpu_s"):
        # Work per step independent of how much of the (shared) machine the run got.
        out["cpu_us_per_step"] = out["cpu_s"] / (out["B"] * out["T"]) * 1e6
    return out


def plan(args):
    B, T, Tn, Tl = args.batch, args.steps, args.numpy_steps, args.layout_steps
    f32 = dict(dtype="float32", B=B, T=T)
    main = [
        dict(name="run_batch f32, 2 host devices", kind="run_batch", devices=2, **f32),
        dict(name="engine f32", kind="engine", **f32),
        dict(name="engine f64", kind="engine", dtype="float64", B=B, T=T),
        dict(name="numpy reference f64", kind="numpy", dtype="float64", B=B, T=Tn),
        dict(name=f"memory: engine f32 B={args.mem_batch} T={T}", kind="engine", dtype="float32", B=args.mem_batch, T=T, reps=1),
        dict(name=f"memory: engine f32 B={args.mem_batch} T={10 * T}", kind="engine", dtype="float32", B=args.mem_batch, T=10 * T, reps=1),
        dict(name="IK f32 (fast math), 2 host devices", kind="ik", dtype="float32", N=args.ik_poses, devices=2),
        dict(name="IK f32 (fast math), 1 device", kind="ik", dtype="float32", N=args.ik_poses),
        dict(name="IK f32 (XLA atan2), 1 device", kind="ik", dtype="float32", N=args.ik_poses, patches=["exact_math"]),
        dict(name="IK f64, 1 device", kind="ik", dtype="float64", N=args.ik_poses),
        dict(name="IK numpy f64", kind="ik", dtype="float64", N=args.ik_poses, numpy=True),
        dict(name="primitives (10^7 elements)", kind="prims", dtype="float32", N=args.prim_elements),
    ]
    layouts = []
    if args.layouts:
        lp = [x for x in args.layout_patches.split(",") if x]
        lt = dict(dtype="float32", B=B, T=Tl, reps=3, patches=lp)
        tag = "".join(" + " + x for x in lp)
        for u in (1, 4, 8, 16):
            layouts.append(dict(name=f"scan(vmap) unroll {u}{tag}", kind="local", layout="scan_vmap", unroll=u, **lt))
        for u in (1, 8):
            layouts.append(dict(name=f"vmap(scan) unroll {u}{tag}", kind="local", layout="vmap_scan", unroll=u, **lt))
        for u in (1, 4, 8):
            layouts.append(dict(name=f"scan(vmap) unroll {u}, shard_map 2 devices{tag}", kind="local",
                                layout="scan_vmap", unroll=u, shard=True, devices=2, **lt))
        layouts.append(dict(name=f"engine f32 (same T){tag}", kind="engine", **lt))
        if not lp:
            for p in (["fast_trig"],):
                layouts.append(dict(name="engine f32 + " + " + ".join(p), kind="engine", **dict(lt, patches=p)))
        for b in (1024, 16384):  # tile per device: rows per chunk / 2
            layouts.append(dict(name=f"run_batch f32, 2 host devices, chunk {b}", kind="run_batch", devices=2,
                                dtype="float32", B=b, T=max(2, B * Tl // b)))
    prof = []
    if args.profile:
        for p in args.profile_patches.split(";"):
            p = [x for x in p.split(",") if x]
            prof.append(dict(name="profile engine f32" + "".join(" + " + x for x in p), kind="profile",
                             dtype="float32", B=B, T=args.profile_steps, patches=p))
    configs = ([] if args.no_main else main) + layouts + prof
    if args.baseline:
        # Side by side: every row also against another checkout's jaxik (e.g. the
        # integration branch), run right after it so both see the same machine load.
        base = os.path.abspath(args.baseline)
        configs = [c for cfg in configs for c in (cfg, dict(cfg, name=cfg["name"] + " [baseline]", root=base))
                   if not (c.get("root") and c.get("patches"))]
    return configs


def plan_gpu(args, n):
    """The same measurements on the ``n`` GPUs: 10^4..10^6 rows per device (T = --gpu-steps)."""
    T = args.gpu_steps
    out = []
    for per in (10**4, 10**5, 10**6):
        out.append(dict(name=f"run_batch f32, {per} rows/device", kind="run_batch", platform="gpu",
                        dtype="float32", B=per * n, T=T))
    for per in (10**4, 10**5, 10**6):
        out.append(dict(name=f"IK f32, {per} poses/device", kind="ik", platform="gpu", dtype="float32", N=per * n))
    out.append(dict(name="run_batch f64, 10^5 rows/device", kind="run_batch", platform="gpu", dtype="float64",
                    B=10**5 * n, T=T))
    return out


def gpu_or_exit():
    """``(GPU name, count)``, or a clear exit when JAX sees none (no CUDA jaxlib, no device).

    Asked in a subprocess so that this driver never holds GPU memory of its own."""
    code = "import jax; g = jax.devices('gpu'); print('GPU', len(g), g[0].device_kind)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("GPU ")]
    if proc.returncode != 0 or not line:
        why = (proc.stderr.strip().splitlines() or ["?"])[-1]
        sys.exit(f"bench_step.py --device gpu: no GPU visible to JAX ({why}). "
                 "Install jax[cuda12] on a machine with an NVIDIA GPU, or run without --device gpu.")
    _, n, name = line[0].split(" ", 2)
    return name, int(n)


def fmt_row(r):
    if "error" in r:
        return f"{r['name']:<56} ERROR: {r['error'][:120]}"
    rate = r.get("steps_per_s")
    rate_s = f"{rate / 1e6:8.3f} M/s" if rate else (f"{r['ik_per_s'] / 1e6:8.2f} M IK/s" if "ik_per_s" in r else "")
    size = f"B={r.get('B', '')} T={r.get('T', '')}" if "B" in r else (f"N={r['N']}" if "N" in r else "")
    cpu = f"{r['cpu_us_per_step']:6.3f} cpu-us/step" if "cpu_us_per_step" in r else " " * 17
    fus = f"  {r['fusions']} fusions" if "fusions" in r else ""
    return (f"{r['name']:<56} {size:<15} {rate_s:>14} {cpu}  compile {r.get('compile_s', 0):6.1f} s  "
            f"run {r.get('run_s', 0):7.2f} s (cpu {r.get('cpu_s', 0):7.2f})  RSS {r.get('peak_rss_mb', 0):6.0f} MB"
            f"{fus}  [{r.get('device', 'numpy')}, load {r.get('load_avg', 0):.1f}]")


def summarize(results, args):
    by = {r["name"]: r for r in results}
    rb, npy = by.get("run_batch f32, 2 host devices", {}), by.get("numpy reference f64", {})
    ik2 = by.get("IK f32 (fast math), 2 host devices", {})
    lines = []
    for name, r in by.items():
        if name.startswith("run_batch f32, 2 host devices") and "steps_per_s" in r:
            lines.append(f"{name}: {r['steps_per_s'] / 1e6:.2f} M trajectory-steps/s (target >= 6), "
                         f"{r['cpu_us_per_step']:.3f} CPU-us/step, compile {r['compile_s']:.1f} s (target <= 10), "
                         f"peak RSS {r['peak_rss_mb']:.0f} MB (target < 1024)")
    if "steps_per_s" in rb and "steps_per_s" in npy:
        lines.append(f"run_batch / numpy reference: {rb['steps_per_s'] / npy['steps_per_s']:.1f}x wall, "
                     f"{npy['cpu_us_per_step'] / rb['cpu_us_per_step']:.1f}x in CPU time")
    if "ik_per_s" in ik2:
        lines.append(f"IK f32 alone, 2 host devices: {ik2['ik_per_s'] / 1e6:.1f} M/s (target >= 40)")
    m1 = by.get(f"memory: engine f32 B={args.mem_batch} T={args.steps}", {})
    m10 = by.get(f"memory: engine f32 B={args.mem_batch} T={10 * args.steps}", {})
    if "peak_rss_mb" in m1 and "peak_rss_mb" in m10:
        lines.append(f"peak RSS at T and 10 T: {m1['peak_rss_mb']:.0f} MB -> {m10['peak_rss_mb']:.0f} MB "
                     f"({m10['peak_rss_mb'] / m1['peak_rss_mb']:.2f}x)")
    for r in results:
        if r["name"].endswith(" [baseline]"):
            cand = by.get(r["name"][: -len(" [baseline]")], {})
            key = "steps_per_s" if "steps_per_s" in r else "ik_per_s"
            if key in r and key in cand:
                ratio = cand[key] / r[key]
                cpu = (f", CPU time {r['cpu_us_per_step'] / cand['cpu_us_per_step']:.2f}x"
                       if "cpu_us_per_step" in r and "cpu_us_per_step" in cand else "")
                lines.append(f"{cand['name']}: {ratio:.2f}x the baseline (wall){cpu}")
    lay = [r for r in results if r.get("kind") == "local" and "steps_per_s" in r]
    if lay:
        best = max(lay, key=lambda r: r["steps_per_s"])
        lines.append(f"fastest local layout: {best['name']} at {best['steps_per_s'] / 1e6:.2f} M/s")
    return lines


def _cpu_model():
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "?"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--batch", type=int, default=4096, help="trajectories B (default 4096)")
    ap.add_argument("--steps", type=int, default=3000, help="time steps T (default 3000)")
    ap.add_argument("--numpy-steps", type=int, default=100, help="steps for the NumPy reference (default 100)")
    ap.add_argument("--layout-steps", type=int, default=300, help="steps for the layout runs (default 300)")
    ap.add_argument("--mem-batch", type=int, default=512, help="B of the T vs 10 T memory runs (default 512)")
    ap.add_argument("--ik-poses", type=int, default=1 << 20, help="poses for the IK-alone runs")
    ap.add_argument("--prim-elements", type=int, default=10**7, help="elements for the primitive timings")
    ap.add_argument("--profile-steps", type=int, default=50, help="steps of the profiled run")
    ap.add_argument("--profile-patches", default="",
                    help="';'-separated patch sets (each ','-separated) to profile, e.g. ';fast_trig'")
    ap.add_argument("--layout-patches", default="",
                    help="','-separated experimental patches applied to every layout run (e.g. fast_trig)")
    ap.add_argument("--baseline", metavar="ROOT",
                    help="also run every row against the jaxik of this checkout (e.g. /work/main), side by side")
    ap.add_argument("--device", choices=("cpu", "gpu"), default="cpu",
                    help="gpu: the run_batch and IK measurements on the GPUs, 10^4..10^6 rows per device")
    ap.add_argument("--gpu-steps", type=int, default=1000, help="time steps T of the GPU run_batch rows")
    ap.add_argument("--layouts", action="store_true", help="also time layouts, unrolls, sharding, math variants")
    ap.add_argument("--profile", action="store_true", help="also profile which fused kernels dominate")
    ap.add_argument("--no-main", action="store_true", help="skip the main table (with --layouts / --profile)")
    ap.add_argument("--only", help="run only configurations whose name contains this text")
    ap.add_argument("--quick", action="store_true", help="smoke run: B=256, T=100, small IK and primitive sizes")
    ap.add_argument("--timeout", type=int, default=3600, help="seconds per configuration")
    ap.add_argument("--out", default=str(HERE / "results" / "bench_step.json"))
    args = ap.parse_args(argv)
    if args.worker:
        worker_main(json.loads(args.worker))
        return
    if args.quick:
        args.batch, args.steps, args.numpy_steps, args.layout_steps = 256, 100, 20, 50
        args.mem_batch, args.ik_poses, args.prim_elements, args.profile_steps = 64, 1 << 14, 10**5, 10
    gpu = gpu_or_exit() if args.device == "gpu" else None
    configs = plan_gpu(args, gpu[1]) if gpu else plan(args)
    if args.only:
        configs = [c for c in configs if args.only in c["name"]]
    meta = dict(load_avg_start=os.getloadavg(), cpus=os.cpu_count(), argv=sys.argv[1:], gpu=gpu,
                cpu_model=_cpu_model(), started=time.strftime("%Y-%m-%d %H:%M:%S %Z"))
    print(f"# {meta['started']}  {meta['cpu_model']} x{meta['cpus']}  GPU {gpu or 'none'}  "
          f"load {meta['load_avg_start']}", flush=True)
    results = []
    for cfg in configs:
        res = run_config(cfg, args.timeout)
        res["load_avg"] = os.getloadavg()[0]
        results.append(res)
        print(fmt_row(res), flush=True)
        if res.get("kind") == "prims" and "gelem_per_s" in res:
            for fn, v in res["gelem_per_s"].items():
                print(f"    {fn:<7} fast {v['fast_f32']:6.3f}  jnp {v['jnp_f32']:6.3f}  numpy {v['numpy_f32']:6.3f}  G elem/s")
        if res.get("kind") == "profile" and "kernels" in res:
            print(f"    sum of kernels {res['kernel_us_per_step']:.0f} us/step over {res['n_kernels']} kernels; by stage:")
            for st, us in res["stage_us_per_step"].items():
                print(f"    {us:8.1f} us  {st}")
            print("    top kernels:")
            for k in res["kernels"]:
                print(f"    {k['us_per_step']:8.1f} us  {k['kernel']:<34} {k['shape']:<22} {k['ops']}")
    summary = summarize(results, args)
    print("\n".join(["", *summary]))
    meta["load_avg_end"] = os.getloadavg()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(dict(meta=meta, results=results, summary=summary), indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
