"""What the workers of ``bench_step.py`` run and patch: the JAX setup, the input batch,
timing helpers, the experimental patches (``PATCHES``), the engine's structure written
out (:func:`_local_kernel`) and the stage scopes of the profile (:func:`_scope_stages`).

Every import of JAX or jaxik is inside a function: a worker configures JAX
(:func:`_setup_jax`, device count, x64) before anything starts its backends.
"""

from __future__ import annotations

import time

DT = 0.01
SEED = 0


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


def _fusions(compiled):
    """Fused kernels in the optimized HLO (nearly all of them run once per time step)."""
    return compiled.as_text().count(" fusion(")


def _device_name(jax):
    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', '?')} x{jax.device_count()}"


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
    M.fk_parts = scoped(M.fk_parts, "drive_fk")
    M.update = scoped(M.update, "metric_update")
    Pa.evaluate = scoped(Pa.evaluate, "path_eval")
    Bt.evaluate = Pa.evaluate
