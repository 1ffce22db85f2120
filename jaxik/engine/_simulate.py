"""One trajectory, one setting, full histories: ``jaxik.simulate``."""

from __future__ import annotations

from typing import NamedTuple


import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from jaxik.core import _registry
from jaxik.core._registry import Method
from jaxik.engine import _step
from jaxik.core._compile import jit_with, kernel_compiler_options
from jaxik.core._program import Pose
from jaxik.engine._metrics import Metrics
from jaxik.core._params import ArmParams, DriveParams, GeneratorParams, MetricParams, Settings
from jaxik.core._run_keys import check_dt_in_dtype
from jaxik.core._trajectory import Trajectory
from jaxik.core._validate import concrete


class Run(NamedTuple):
    """Histories of one run (leading axis: time) and its summary ``metrics``.

    ``q``/``q7`` are the program emitted at each step; after a stop they hold the last
    emitted program (NaN if nothing was ever emitted). ``q_act``/``r_act`` are what the
    rate-limited drives reached; ``jump``, ``reversal``, ``violation`` and ``limit_entry``
    flag the steps that the summary metrics count (same update, :mod:`jaxik.engine._metrics`).
    """

    t: Float[Array, "T"]
    q: Float[Array, "T 6"]
    q7: Float[Array, "T"]
    J: Float[Array, "T 6"]
    J_total: Float[Array, "T"]
    J_plus: Float[Array, "T"]
    J_minus: Float[Array, "T"]
    direction: Int[Array, "T"]
    reachable: Bool[Array, "T"]
    emitted: Bool[Array, "T"]
    stopped: Bool[Array, "T"]
    stop_reason_at: Int[Array, "T"]
    q_act: Float[Array, "T 7"]
    r_act: Float[Array, "T 3"]
    contour_error: Float[Array, "T"]
    orientation_error: Float[Array, "T"]
    jump: Bool[Array, "T 6"]
    reversal: Bool[Array, "T 6"]
    violation: Bool[Array, "T 7"]
    limit_entry: Bool[Array, "T 7"]
    metrics: Metrics
    J_hold: Float[Array, "T"] | None = None  # GeneratorOutput.J_hold (NaN for most methods)

    def summary(self) -> dict:
        """The summary metrics as plain Python / NumPy values."""
        return {k: np.asarray(v).tolist() for k, v in self.metrics._asdict().items()}


def _run(traj: Trajectory, settings: Settings, q7_0, state0=None, last=None, *, method: Method) -> Run:
    """The jitted scan of :func:`_simulate` for ``method`` in ``traj``'s dtype, compiled with the
    engine's options (:func:`jaxik.core._compile.kernel_compiler_options`: for float32
    steps on CPU, the same as the batch kernel's, so that the two programs' rows agree)."""
    opts = kernel_compiler_options(method, jnp.dtype(traj.r.dtype).name, jax.devices()[:1])
    return jit_with(_simulate, opts, static_argnames=("method",))(traj, settings, q7_0, state0, last, method=method)


def _simulate(traj: Trajectory, settings: Settings, q7_0, state0=None, last=None, *, method: Method) -> Run:
    dtype = traj.r.dtype
    dt = traj.t[1] - traj.t[0]
    s_all = traj.arc_length.astype(dtype)
    T = traj.t.shape[0]
    # ``last`` (traced): the run ends at step ``last`` (a batch row's own duration,
    # jaxik.row_steps); later steps leave the carry as it was, as in the batch kernel, and
    # one compiled program serves every length.
    end = T - 1 if last is None else last

    def program(j):  # a look-ahead method's view of the path (jaxik.engine._step.ahead)
        j = jnp.minimum(j, T - 1)
        return Pose(traj.r[j], traj.a[j], traj.b[j])

    def body(c, xs):
        carry, last_q = c
        r, a, b, s, t, k = xs
        new, out, smp = _step.step(carry, Pose(r, a, b), s, t, k, settings, dt, method, program)
        if last is not None:
            new = jax.tree.map(lambda x, y: jnp.where(k <= end, x, y), new, carry)
        carry = new
        last_q = jnp.where(out.emitted & (k <= end), out.q, last_q)
        hist = (last_q, out, smp)
        return (carry, last_q), hist

    c0 = _step.init(dtype, q7_0, method) if state0 is None else _step.Carry(state0, _step.metrics.init(dtype))
    carry0 = (c0, jnp.full(6, jnp.nan, dtype))
    xs = (traj.r, traj.a, traj.b, s_all, traj.t, jnp.arange(T, dtype=jnp.int32))
    (carry, _), (q_hist, out, smp) = jax.lax.scan(body, carry0, xs)
    # q7 after a stop holds its last emitted value.
    last_k = jnp.maximum(carry.metrics.n_emitted - 1, 0)
    q7_hist = jnp.where(out.stopped & ~out.emitted, out.q7[last_k], out.q7)
    metrics = _step.finish(carry, s_all[end], traj.t[end], dt, settings)
    return Run(
        t=traj.t, q=q_hist, q7=q7_hist, J=out.J, J_total=out.J_total, J_plus=out.J_plus,
        J_minus=out.J_minus, direction=out.direction, reachable=out.reachable,
        emitted=out.emitted, stopped=out.stopped, stop_reason_at=out.stop_reason,
        q_act=smp.q_act, r_act=smp.r_act, contour_error=smp.contour_error,
        orientation_error=smp.orientation_error, jump=smp.jump, reversal=smp.reversal,
        violation=smp.violation, limit_entry=smp.limit_entry, metrics=metrics, J_hold=out.J_hold,
    )


def check_type(name, value, cls):
    if not isinstance(value, cls):
        raise ValueError(f"{name} must be a jaxik.{cls.__name__}, got {type(value).__name__}")


def check_one_setting(name, value, ref):
    # One setting per run: a batched parameter pytree is the batch engine's input.
    leaves = jax.tree_util.tree_leaves_with_path(value)
    for (path, x), y in zip(leaves, jax.tree.leaves(ref)):
        if jnp.ndim(x) != jnp.ndim(y):
            raise ValueError(
                f"simulate runs one setting: {name}{jax.tree_util.keystr(path)} must have shape "
                f"{jnp.shape(y)}, got {jnp.shape(x)} (batches of settings go to the batch engine)"
            )


def simulate(
    traj: Trajectory,
    settings: Settings | ArmParams | None = None,
    gen: GeneratorParams | None = None,
    drive: DriveParams | None = None,
    metric: MetricParams | None = None,
    q7_0: float = 0.0,
    *,
    arm: ArmParams | None = None,
    state0=None,
    steps: int | None = None,
) -> Run:
    """Run one setting's method along one trajectory, with full histories.

    ``simulate(traj, settings)`` takes a :class:`jaxik.Settings` (its ``method``: the
    fixed base, the relay, or any registered per-sample method). The older spelling
    ``simulate(traj, arm, gen, drive, metric)`` still works (``gen.enabled = False`` is
    the fixed base).

    Args:
        traj: one sampled path (no batch axis); ``dt`` is its sampling step.
        settings: one :class:`jaxik.Settings` (or, the older spelling, the ``ArmParams``).
        gen, drive, metric: the older spelling's parameters (seed defaults when omitted).
        q7_0: the vehicle's start position.
        state0: the method step's initial state instead of ``init(dtype, q7_0)`` (e.g. the
            oracle's plan follower, :func:`jaxik.methods._plan.plan_init`). For a whole-path
            solver with a replay step (``oracle``) it defaults to solving ``traj`` first
            (``replay_init``, :func:`jaxik.oracle`), so ``simulate`` replays the recovered plan.
        steps: run only the first ``steps`` steps of ``traj`` (a batch row's own length,
            :func:`jaxik.row_steps`); the histories are cut to them. Trajectories whose
            lengths round up to the same multiple of 512 (:func:`simulate_length`) share one
            compiled program per method and dtype, whatever ``steps``.

    Returns:
        A :class:`Run` with full histories and summary ``metrics``.
    """
    if isinstance(settings, Settings):
        if any(v is not None for v in (gen, drive, metric, arm)):
            raise ValueError("simulate(traj, settings) takes the parameters inside the Settings, "
                             "not also as arm/gen/drive/metric")
        check_one_setting("settings", settings, Settings())
    else:
        if settings is not None and arm is not None:
            raise ValueError("simulate: arm given twice (positionally and as arm=)")
        if settings is not None and not isinstance(settings, ArmParams):
            hint = (f"; for method {settings!r} pass jaxik.Settings(method={settings!r})"
                    if isinstance(settings, str) else "")
            raise ValueError(f"settings must be a jaxik.Settings (or, the older spelling simulate(traj, arm, gen, "
                             f"drive, metric), a jaxik.ArmParams), got {type(settings).__name__} {settings!r:.60}{hint}")
        arm = settings if settings is not None else arm
        arm = ArmParams() if arm is None else arm
        gen = GeneratorParams() if gen is None else gen
        drive = DriveParams() if drive is None else drive
        metric = MetricParams() if metric is None else metric
        for name, value, cls in (("arm", arm, ArmParams), ("gen", gen, GeneratorParams),
                                 ("drive", drive, DriveParams), ("metric", metric, MetricParams)):
            check_type(name, value, cls)
            check_one_setting(name, value, cls())
        settings = Settings(arm=arm, gen=gen, drive=drive, metric=metric)
    check_type("traj", traj, Trajectory)
    if jnp.ndim(traj.t) != 1:
        raise ValueError(f"simulate takes one trajectory: traj.t must be 1-D, got shape {jnp.shape(traj.t)}")

    if not np.isfinite(q7_0):
        raise ValueError(f"q7_0 must be finite, got {q7_0!r}")
    r = jnp.asarray(traj.r)
    dtype = r.dtype if jnp.issubdtype(r.dtype, jnp.floating) else jnp.float32
    t_host = concrete(traj.t)
    if t_host is not None:  # the run computes in traj.r's dtype: its step must survive the rounding
        check_dt_in_dtype(f"traj.t's step dt (simulate computes in {jnp.dtype(dtype).name}, the dtype of traj.r)",
                          (t_host[1] - t_host[0]).item(), jnp.dtype(dtype).name, steps=t_host.shape[0])
    cast = lambda x: None if x is None else jnp.asarray(x, dtype)  # noqa: E731
    traj = Trajectory(t=cast(traj.t), r=cast(traj.r), a=cast(traj.a), b=cast(traj.b), s=cast(traj.s))
    method = _registry.get(settings.method)  # the one look-up: the step is handed the Method
    if state0 is None and not method.is_step:
        if method.replay_init is None:
            raise ValueError(f"simulate: method {settings.method!r} is a whole-path solver without a replay "
                             "step; run it through the batch engine (jaxik.run_batch)")
        if q7_0 != 0.0:
            raise ValueError(f"simulate: method {settings.method!r} starts at q7 = 0 (its grid), got q7_0 = {q7_0!r}")
        state0 = method.replay_init(traj, settings)
    if method.update is None:
        raise ValueError(f"method {settings.method!r} is a whole-path solver: it has no per-sample step "
                         "(run it through the batch engine)")
    T = int(np.shape(traj.t)[0])
    if steps is not None and (isinstance(steps, bool) or not isinstance(steps, (int, np.integer))
                              or not 1 <= steps <= T):
        raise ValueError(f"steps must be an integer in [1, {T}] (the trajectory's length), got {steps!r}")
    n = T if steps is None else int(steps)
    fields = ("t", "r", "a", "b", "s")
    host = {f: concrete(getattr(traj, f)) for f in fields if getattr(traj, f) is not None}
    if any(v is None for v in host.values()):  # traced (inside a jit or vmap): no padding, no host cut
        if steps is None:
            return _run(traj, settings, jnp.asarray(q7_0, dtype), state0, method=method)
        host = None
    # One compiled program per length bucket (simulate_length): the trajectory is padded
    # with copies of its last pose (the times go on at dt) and the run ends at step n - 1,
    # the carry frozen after it as in the batch kernel, so that runs of 300 and 400 steps
    # share one program.
    if host is not None:
        settings = _uniform_leaves(settings, dtype)
    if host is not None and simulate_length(T) > T:
        pad = simulate_length(T) - T
        t = host["t"]
        more = {"t": t[-1] + (t[1] - t[0]) * np.arange(1, pad + 1, dtype=t.dtype)}
        traj = Trajectory(**{f: None if f not in host else jax.device_put(
            np.concatenate([host[f], more[f] if f in more else np.repeat(host[f][-1:], pad, axis=0)]))
            for f in fields})
    as_other = method.batch_as is not None and jnp.dtype(dtype).name in method.batch_as[2]
    if as_other:
        # The batch engine's mapping (Method.batch_as: the fixed base's float32 rows as the
        # relay with its generator off): one compiled program serves both methods'
        # replays. The fields the other method computes and this one never does are NaN,
        # as this method's own step leaves them (tests/test_batch.py checks every field).
        to, as_settings, _, unset = method.batch_as
        settings, method = as_settings(settings), _registry.get(to)
    run = _run(traj, settings, jnp.asarray(q7_0, dtype), state0, jnp.asarray(n - 1, jnp.int32),
               method=method)
    if as_other:
        run = run._replace(**{f: np.full(np.shape(getattr(run, f)), np.nan, np.dtype(dtype)) for f in unset})
    # Cut on the host and put back (device_put: jnp.asarray of a host array compiles a
    # conversion per shape, and an eager slice of a device array one per length).
    cut = {f: jax.device_put(np.asarray(getattr(run, f))[:n]) for f in run._fields if f != "metrics"}
    return run._replace(**cut)


def _uniform_leaves(settings: Settings, dtype) -> Settings:
    """``settings`` with every float leaf a host array of ``dtype`` and every bool leaf one
    of bool: the same numbers the step casts them to (``cast_floats``), but one argument
    signature, so that a setting written with Python floats (weakly typed) and one read
    from a table (NumPy scalars) share the compiled program."""
    def leaf(x):
        v = concrete(x)
        if v is None:
            return x
        return v.astype(dtype) if v.dtype.kind == "f" else v.astype(bool) if v.dtype.kind == "b" else x
    return jax.tree.map(leaf, settings)


SIMULATE_BUCKET = 512


def simulate_length(steps: int) -> int:
    """The length :func:`simulate` runs a trajectory of ``steps`` samples on: the next
    multiple of ``SIMULATE_BUCKET``. Every length in one bucket shares one compiled
    program (compiling one costs seconds; the padded steps, milliseconds)."""
    return -(-int(steps) // SIMULATE_BUCKET) * SIMULATE_BUCKET
