"""The worker side of ``bench_step.py``: one configuration per process
(``python benchmarks/bench_step.py --worker CFG``), its result as one ``RESULT {json}`` line."""

from __future__ import annotations

import json
import resource
import time

from _step_kernels import (DT, PATCHES, SEED, STAGES, _batch, _device_name, _fingerprint, _fusions, _local_kernel,
                           _scope_stages, _setup_jax, _timed)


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


def _run_ratio(cfg):
    """kind = ratio: warm ``run_batch`` rows and the NumPy reference in ONE process,
    interleaved (``reps`` rounds of: each run_batch case, then the reference), so every
    ratio compares runs of the same minutes on the same (shared) machine.

    ``cases``: {name: {"method": ..., "params": {...}}} (default: the relay alone);
    ``numpy_steps``: steps of the reference round (0: none). Reports each case's best and
    median warm wall time and CPU time, and the ratios of the medians."""
    jax = _setup_jax(cfg)
    for p in cfg.get("patches", []):
        PATCHES[p]()
    import statistics

    import jax.numpy as jnp
    import numpy as np

    import jaxik
    from jaxik.testing import reference_batch

    B, T, Tn = cfg["B"], cfg["T"], cfg.get("numpy_steps", 100)
    hold = cfg.get("hold")
    cases = cfg.get("cases") or {"relay": {"method": "relay"}}
    settings = {}
    for name, c in cases.items():
        params = c.get("params")
        if params is not None:
            params = jaxik.methods.get(c["method"]).params(**params)
        settings[name] = jaxik.Settings(method=c["method"], params=params)
    kw = dict(family="seed_like", n_paths=B, seed=SEED, steps=T, dt=DT, dtype=cfg["dtype"], chunk_size=B, hold=hold)
    fp = {}
    for name, st in settings.items():  # compile
        df = jaxik.run_batch(settings=st, **kw)
        fp[name] = {"n_emitted": int(df["n_emitted"].sum()), "completed": int(df["completed"].sum())}
    if Tn:
        with jax.enable_x64(True):
            paths, sets = _batch(jax, B, jnp.float64)
            paths, sets = jax.tree.map(np.asarray, (paths, sets))
    walls = {n: [] for n in settings} | ({"numpy": []} if Tn else {})
    cpus = {n: [] for n in walls}
    for _ in range(cfg.get("reps", 3)):
        for name, st in settings.items():
            c0, t0 = time.process_time(), time.perf_counter()
            jaxik.run_batch(settings=st, **kw)
            walls[name].append(time.perf_counter() - t0)
            cpus[name].append(time.process_time() - c0)
        if Tn:
            c0, t0 = time.process_time(), time.perf_counter()
            reference_batch(paths, sets, Tn, DT)
            walls["numpy"].append(time.perf_counter() - t0)
            cpus["numpy"].append(time.process_time() - c0)
    out = {}
    for name in walls:
        steps = B * (Tn if name == "numpy" else T)
        med = statistics.median(walls[name])
        out[name] = dict(M_per_s_median=steps / med / 1e6, M_per_s_best=steps / min(walls[name]) / 1e6,
                         cpu_us_per_step=statistics.median(cpus[name]) / steps * 1e6, walls=walls[name])
    ratios = {}
    names = list(walls)
    for a in names:
        for b in names:
            if a != b:
                ratios[f"{a}/{b}"] = out[a]["M_per_s_median"] / out[b]["M_per_s_median"]
    first = names[0]
    return dict(cases=out, ratios=ratios, fingerprint=fp, steps_per_s=out[first]["M_per_s_median"] * 1e6,
                run_s=statistics.median(walls[first]), cpu_s=statistics.median(cpus[first]),
                device=_device_name(jax))


WORKERS = {"engine": _run_step_kernel, "local": _run_step_kernel, "run_batch": _run_run_batch,
           "numpy": _run_numpy, "ik": _run_ik, "prims": _run_prims, "profile": _run_profile, "ratio": _run_ratio}


def worker_main(cfg):
    out = WORKERS[cfg["kind"]](cfg)
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print("RESULT " + json.dumps(out), flush=True)
