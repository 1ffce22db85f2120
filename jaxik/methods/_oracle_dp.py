"""The feasibility oracle's dynamic programme: the grid, the per-step cell update, the forward
DP, the backward plan recovery and :func:`oracle_batch` (the API and the registry entry:
:mod:`jaxik.methods._oracle`; the plan follower: :mod:`jaxik.methods._plan`).

Definition (issue 9, section 1), followed exactly for the defaults:

- **Grid and moves.** ``q7 = j·h`` with ``h = q̇7*·dt / m`` (``m = refine``, default 1),
  ``|q7| < q7_max``, starting at ``q7(0) = 0`` like the relay; each step the base moves by
  up to ``m`` cells (−1, 0, +1 for ``m = 1``). Every motion of the relay is on this grid,
  so *relay clean ⇒ oracle feasible* (up to the rounding of the relay's summed ``q7``).
- **Clean step** at cell j: reachable, ``|q_i| < q_i,max`` (i = 1..6) and ``|q7| < q7_max``,
  written as :mod:`jaxik.engine._metrics` writes them (a violation is ``|q|/q_max >= 1``).
- **Clean transition** j → j': no jump, i.e. not ``|Δq_i|/dt > jump_speed`` (the metrics'
  jump) for any of q1..q6.
- ``feasible``: some move sequence is clean at every step of the run;
  ``progress``: the fraction of the path (arc length, as the metrics' ``progress``) up to
  the last step that some clean sequence reaches; ``J_star``: the min over clean
  sequences of the peak over the run of ``J`` (the enabled indicators' max, the
  generator's ``J_total``), by a min-max dynamic programme, ``+inf`` if infeasible.
- ``drive_feasible`` (issue 18, item 2): the same on the same grid with the drives' rate
  limits on every transition too: ``|Δq_i|/dt <= ω_i,max`` (i = 1..6) and
  ``|Δq7|/dt <= v7_max``, each up to :data:`jaxik.engine._metrics.DRIVE_SLACK` as the
  drivable level judges them; ``drive_progress`` and ``drive_J_star`` likewise. It is the
  drivable level without its reversal-rate and contour criteria (no plan-free bound can
  check those), so *relay drivable ⇒ drive_feasible* (on the grid) and *drive_feasible ⇒
  feasible*. Its value table ``VD`` runs in the same pass, on the same cells and IK: its
  transitions are a subset of the clean ones, so its alive cells lie inside the clean band.
- ``blocking`` (where infeasible): at the first step where no clean sequence survives,
  the constraint that stopped the candidate that got furthest. Candidates are the cells
  within ``m`` of a cell alive at the step before; each is checked in the order
  reach → joint limits → jump → q7 limit, and the candidate that passed the most checks
  names the blocking constraint (for joint limits: the joint of the candidate nearest to
  its limits). To tell "q7 limit" from the others the grid carries ``m`` guard cells
  beyond ``±q7_max`` on each side, which are never clean.

The kernel (per path; :mod:`jaxik.methods._oracle_cells`): the value table ``V`` (the
best peak J of a clean sequence ending in each cell, ``+inf`` where none), ``VD`` and the
step before's joints live in one buffer with two tables (read, written: in turn), so
memory is flat in the number of steps. Pruning: the next alive set lies within ``m``
cells of the current one, so a round of AHEAD steps computes the probes (the IK and
indicators of :func:`jaxik.core._program.probe`, as separate scalars) only at the cells
within AHEAD·m of the alive cells' bounding interval at its start, all AHEAD steps
together, and each step updates the cells within (t + 1)·m of it; once a path is dead
no round runs, and in a batch none runs after the round that reaches the path's end (its
pose no longer changes: the outputs are those of the whole run, docs/method.md; on
seed_like paths, which end at a third of the default run, the oracle costs ~3x less). The
probes are probe's formulas in another XLA fusion: their last bits
differ on some cells, so ``J_star`` agrees with a DP on probe's own numbers to
a few ulps and every other column exactly (tests/test_oracle.py; benchmarks/README.md,
"The oracle").

Plan recovery (single paths only, :func:`oracle_trajectory`, which
:func:`jaxik.methods._oracle.oracle` calls): a backward pass over the stored value table
(``T × cells`` floats: 24 MB at the defaults in float32), which recomputes the IK at the
``2m + 1`` candidate predecessors of each step. Chosen over recomputation from
checkpoints because it is one forward and one cheap backward scan; batches never store
the table (:func:`oracle_batch`).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from jaxik.core._params import Settings, cast_floats
from jaxik.core._program import Pose, probe
from jaxik.core._trajectory import Trajectory
from jaxik.methods._oracle_cells import (AHEAD, ROW_V, ROW_VD, TABLE, _blocking, _drive, _init, _next_round, _Path,
                                        _probe_ahead, _step)
from jaxik.paths._geometry import Path, at_end as path_at_end, pose_at as path_pose

# Blocking codes: 0 none (feasible), 1 reach, 2..7 the limit of q1..q6, 8 jump, 9 q7 limit.
BLOCK_NONE, BLOCK_REACH, BLOCK_JUMP, BLOCK_Q7_LIMIT = 0, 1, 8, 9
BLOCKING = ("none", "reach", "q1 limit", "q2 limit", "q3 limit", "q4 limit", "q5 limit",
            "q6 limit", "jump", "q7 limit")
DEFAULT_BLOCK = 112


class OracleSummary(NamedTuple):
    """Per-path results of the oracle (batched: leading axis = path)."""

    feasible: Bool[Array, "*b"]
    progress: Float[Array, "*b"]
    J_star: Float[Array, "*b"]  # +inf if infeasible
    blocking: Int[Array, "*b"]  # BLOCKING code, 0 where feasible
    blocking_step: Int[Array, "*b"]  # first step with no clean sequence, -1 where feasible
    last_step: Int[Array, "*b"]  # last step some clean sequence reaches, -1 if none
    cells_evaluated: Int[Array, "*b"]  # IK solutions computed (work done after pruning)
    drive_feasible: Bool[Array, "*b"]  # feasible within the drives' rate limits too
    drive_progress: Float[Array, "*b"]
    drive_J_star: Float[Array, "*b"]  # +inf if not drive_feasible


# ---------------------------------------------------------------- grid
def half_width(q7_dot, q7_max, dt, refine: int) -> int:
    """Static number of cells each side of q7 = 0 for the largest grid of a (batch of)
    setting(s): ``max(N) + m + 1`` with ``N = ceil(q7_max / h) − 1`` (the ``m`` guard cells,
    and one spare in case the kernel's float32 ``N`` rounds one higher than this float64 one)."""
    q7_dot, q7_max = np.asarray(q7_dot, np.float64), np.asarray(q7_max, np.float64)
    h = q7_dot * float(dt) / refine
    n = np.where(h > 0, np.ceil(q7_max / np.where(h > 0, h, 1)) - 1, 0)
    return int(np.max(n)) + int(refine) + 1


def _row_grid(settings: Settings, dt, refine: int, dtype):
    h = (settings.gen.q7_dot * dt / refine).astype(dtype)
    n = jnp.where(h > 0, jnp.ceil(settings.arm.q7_max / jnp.where(h > 0, h, 1)) - 1, 0).astype(jnp.int32)
    return h, n


def _blocking_code(k, tier, joint):
    """The BLOCKING code of the furthest candidate's tier (BLOCK_NONE where no path died)."""
    code = jnp.select([tier <= 0, tier == 1, tier == 2], [BLOCK_REACH, 2 + joint, BLOCK_JUMP], BLOCK_Q7_LIMIT)
    return jnp.where(k >= 0, code, BLOCK_NONE).astype(jnp.int32)


def _solve(pose_at, steps: int, settings: Settings, dt, dtype, *, half, refine, block, keep=False, at_end=None):
    """Forward DP for one path; ``pose_at(k) -> (Pose, s)``. Returns (summary, V history or None).

    ``at_end(k)`` (batches, without ``keep``): whether the pose at step ``k`` is the path's
    end pose, the same at every later step (:func:`jaxik.paths.at_end`). Once a round ends
    there with a cell alive, the rounds end: at a fixed pose a cell stays clean (and within
    the drives) by not moving, and no cell's value drops below the table's least, so every
    later step leaves each output as it is (docs/method.md, "The oracle after the path's
    end"); the path is then alive to the run's last step.

    In rounds of AHEAD steps: the round's probes (:func:`_probe_ahead`), then its steps,
    two an iteration (step k reads the table TABLE[(k + 1) % 2] and writes the other), a
    step past the last one or after a death being inactive, then the counters and the
    next round's bounds (:func:`_next_round`). Without ``keep`` the rounds end once no
    cell is alive (a dead path's later steps would change nothing). A round runs in a
    conditional's branch (always taken), whose kernels XLA CPU does not split over
    threads."""
    settings = cast_floats(settings, dtype)
    dt = jnp.asarray(dt, dtype)
    h, n = _row_grid(settings, dt, refine, dtype)
    kw = dict(half=half, refine=refine, block=block)
    drive = _drive(settings, h, dt, refine)
    S = AHEAD
    i32 = functools.partial(jnp.asarray, dtype=jnp.int32)

    def pair(buf, k0, t, rnd, alive):
        # Steps k0 + t (even: reads TABLE[1], writes TABLE[0]) and k0 + t + 1 (the other way);
        # the number of them after which a cell (a drive-limited one) is alive.
        k = k0 + t
        on = alive & (k < steps)
        buf, a1, d1 = _step(buf, TABLE[1], t, rnd, k, on, settings, drive, h, n, dt, **kw)
        on2 = a1 & (k + 1 < steps)
        buf, a2, d2 = _step(buf, TABLE[0], t + 1, rnd, k + 1, on2, settings, drive, h, n, dt, **kw)
        alive = jnp.where(on2, a2, jnp.where(on, a1, alive))
        return buf, alive, a1.astype(jnp.int32) + a2, d1.astype(jnp.int32) + d2

    def close(buf, k0, rnd, path, alive, count, d_count):
        # The round's counters (cells alive after its first ``count`` steps: once none is,
        # none is after), and the next round.
        died = (count < S) & (k0 + count < steps)
        path = _Path(last_step=jnp.where(count > 0, k0 + count - 1, path.last_step),
                     d_last_step=jnp.where(d_count > 0, k0 + d_count - 1, path.d_last_step),
                     blocking_step=jnp.where(died & (path.blocking_step < 0), k0 + count, path.blocking_step),
                     work=path.work)
        # After a death no cell is alive (the table _next_round reads, TABLE[1], is the step
        # before the death's where that was an even step).
        nxt = _next_round(buf, TABLE[1], rnd, half, refine)
        nxt = nxt._replace(lo=jnp.where(died, 2 * half + 1, nxt.lo).astype(jnp.int32),
                           hi=jnp.where(died, -1, nxt.hi).astype(jnp.int32))
        return path, nxt, died

    def probes(buf, k0, rnd, path):
        poses = jax.vmap(lambda t: pose_at(jnp.minimum(k0 + t, steps - 1))[0])(jnp.arange(S, dtype=jnp.int32))
        buf, work = _probe_ahead(buf, poses, rnd.lo, rnd.hi, settings, h, half=half, refine=refine)
        return buf, path._replace(work=(path.work + work).astype(jnp.int32))

    buf, rnd, path = _init(dtype, half, refine, block)
    if keep:
        def round_(c, k0):
            buf, rnd, path, dead_rnd = c
            # A dead path's rounds compute nothing, so that the death round's table and
            # probes stay in buf for the diagnosis (_blocking).
            buf, path = jax.lax.cond(rnd.lo <= rnd.hi, probes, lambda buf, k0, rnd, path: (buf, path),
                                     buf, k0, rnd, path)

            def one(c, t):
                buf, alive, count, d_count = c
                buf, alive, a, d = pair(buf, k0, 2 * t, rnd, alive)
                return (buf, alive, count + a, d_count + d), jnp.stack([buf[TABLE[0] + ROW_V], buf[TABLE[1] + ROW_V]])

            (buf, alive, count, d_count), hist = jax.lax.scan(one, (buf, rnd.lo <= rnd.hi, i32(0), i32(0)),
                                                              jnp.arange(S // 2, dtype=jnp.int32))
            path, nxt, died = close(buf, k0, rnd, path, alive, count, d_count)
            dead_rnd = jax.tree.map(lambda a, b: jnp.where(died & (path.blocking_step == k0 + count), a, b), rnd,
                                    dead_rnd)
            return (buf, nxt, path, dead_rnd), hist

        rounds = -(-steps // S)
        (buf, _, path, rnd), hist = jax.lax.scan(round_, (buf, rnd, path, rnd), S * jnp.arange(rounds, dtype=jnp.int32))
        hist = hist.reshape(rounds * S, -1)[:steps]
    else:
        hist = None

        def steps_of(buf, k0, rnd, path):
            buf, path = probes(buf, k0, rnd, path)

            def body(c):
                buf, t, alive, count, d_count = c
                buf, alive, a, d = pair(buf, k0, t, rnd, alive)
                return buf, t + 2, alive, count + a, d_count + d

            buf, _, alive, count, d_count = jax.lax.while_loop(
                lambda c: (c[1] < S) & c[2] & (k0 + c[1] < steps), body, (buf, i32(0), jnp.asarray(True), i32(0), i32(0)))
            path, nxt, died = close(buf, k0, rnd, path, alive, count, d_count)
            # The round a path died in is its last: its bounds stay, for the diagnosis.
            return buf, jax.tree.map(lambda a, b: jnp.where(died, a, b), rnd, nxt), path, ~died & alive

        def round_(c):
            buf, k0, rnd, path, _ = c
            buf, rnd, path, going = jax.lax.cond(rnd.lo <= rnd.hi, steps_of,
                                                 lambda buf, k0, rnd, path: (buf, rnd, path, jnp.asarray(False)),
                                                 buf, k0, rnd, path)
            if at_end is not None:
                going = going & ~at_end(jnp.minimum(k0 + S - 1, steps - 1))
            return buf, k0 + S, rnd, path, going

        buf, _, rnd, path, _ = jax.lax.while_loop(lambda c: (c[1] < steps) & c[4], round_,
                                                  (buf, i32(0), rnd, path, jnp.asarray(True)))
    # The last step's table (the only one read: J* is +inf unless the last step has an alive cell).
    if at_end is None:
        last = TABLE[0] if (steps - 1) % 2 == 0 else TABLE[1]
        V, VD = buf[last + ROW_V], buf[last + ROW_VD]
    else:
        # The last step done (the run's, or the round's that reached the path's end) and its
        # table (step k writes TABLE[k % 2]); each level alive there is alive to the run's end.
        even = (path.last_step % 2) == 0
        V = jnp.where(even, buf[TABLE[0] + ROW_V], buf[TABLE[1] + ROW_V])
        VD = jnp.where(even, buf[TABLE[0] + ROW_VD], buf[TABLE[1] + ROW_VD])
        settled = lambda k: (k >= 0) & at_end(jnp.maximum(k, 0))  # noqa: E731
        path = path._replace(last_step=jnp.where(settled(path.last_step), steps - 1, path.last_step),
                             d_last_step=jnp.where(settled(path.d_last_step), steps - 1, path.d_last_step))
    st = path
    J_star = jnp.min(V)
    feasible = st.last_step == steps - 1
    d_feasible = st.d_last_step == steps - 1
    _, s_end = pose_at(jnp.asarray(steps - 1, jnp.int32))

    def progress(last):
        # The metrics' progress: s at the last step done over s at the end (1 for a still path).
        _, s_last = pose_at(jnp.maximum(last, 0))
        prog = jnp.where(s_end > 0, s_last / jnp.where(s_end > 0, s_end, 1), 1.0)
        return jnp.where(last >= 0, jnp.clip(prog, 0, 1), 0.0).astype(dtype)

    summary = OracleSummary(
        feasible=feasible, progress=progress(st.last_step),
        J_star=jnp.where(feasible, J_star, jnp.inf).astype(dtype),
        blocking=jnp.where(feasible, BLOCK_NONE, _blocking_code(st.blocking_step, *_blocking(
            buf, rnd, path, settings, drive, h, n, dt, **kw))),
        blocking_step=jnp.where(feasible, -1, st.blocking_step),
        last_step=st.last_step, cells_evaluated=st.work,
        drive_feasible=d_feasible, drive_progress=progress(st.d_last_step),
        drive_J_star=jnp.where(d_feasible, jnp.min(VD), jnp.inf).astype(dtype),
    )
    return summary, hist


# ---------------------------------------------------------------- plan recovery
def _backward(pose_at, hist, summary: OracleSummary, settings: Settings, dt, dtype, *, half, refine):
    """A plan (cell per step) achieving the optimum of the stored value table ``hist``."""
    m = refine
    settings = cast_floats(settings, dtype)
    dt = jnp.asarray(dt, dtype)
    h, _ = _row_grid(settings, dt, refine, dtype)
    steps = hist.shape[0]
    inf = jnp.asarray(jnp.inf, dtype)
    k_end = jnp.maximum(summary.last_step, 0)
    i_end = jnp.argmin(hist[k_end])  # padded slot
    offs = jnp.arange(-m, m + 1)

    def q_at(k, slots):
        pose, _ = pose_at(k)
        q7 = (slots - m - half).astype(dtype) * h
        return jax.vmap(probe, in_axes=(None, 0, None, None))(pose, q7, settings.arm, settings.gen)[0]

    def body(i_next, k):
        # Predecessor at step k of slot i_next at step k + 1.
        active = k < k_end
        cand = i_next + offs
        Vk = hist[k][cand]
        q_next = q_at(k + 1, i_next[None])[0]
        qc = q_at(k, cand)
        smooth = ~jnp.any(jnp.abs(qc - q_next) / dt > settings.metric.jump_speed, axis=-1)
        ok = (Vk < inf) & (Vk <= hist[k + 1][i_next])
        # The forward pass's choice: the smooth predecessor of least V within the bound
        # (rounding aside there always is one; else the least live one, then any).
        big = jnp.asarray(1e30, dtype)
        score = jnp.where(ok & smooth, Vk, jnp.where(Vk < inf, big, 2 * big))
        i_k = cand[jnp.argmin(score)]
        i_k = jnp.where(active, i_k, i_next)
        return i_k, i_k

    ks = jnp.arange(steps - 2, -1, -1, dtype=jnp.int32)
    _, slots = jax.lax.scan(body, i_end, ks)
    slots = jnp.concatenate([slots[::-1], i_end[None]])
    q7 = (slots - m - half).astype(dtype) * h
    return jnp.where(jnp.arange(steps) <= summary.last_step, q7, jnp.nan)


def _traj_pose_at(traj: Trajectory):
    s_all = traj.arc_length.astype(traj.r.dtype)
    return lambda k: (Pose(traj.r[k], traj.a[k], traj.b[k]), s_all[k])


@functools.partial(jax.jit, static_argnames=("half", "refine", "block"))
def oracle_trajectory(traj: Trajectory, settings: Settings, *, half, refine, block):
    """The forward DP and the plan recovery on one trajectory: ``(summary, plan q7 (T,))``."""
    dtype = traj.r.dtype
    dt = traj.t[1] - traj.t[0]
    pose_at = _traj_pose_at(traj)
    steps = traj.t.shape[0]
    summary, hist = _solve(pose_at, steps, settings, dt, dtype, half=half, refine=refine, block=block, keep=True)
    plan = _backward(pose_at, hist, summary, settings, dt, dtype, half=half, refine=refine)
    return summary, plan

# ---------------------------------------------------------------- batches
def oracle_batch(paths: Path, settings: Settings, steps: int, dt, *, half: int, refine: int = 1,
                 block: int = DEFAULT_BLOCK, batch_size: int | None = None, shared=None,
                 to_path_end: bool = True) -> OracleSummary:
    """Oracle summaries of rows i = (path i, setting i), like :func:`jaxik.engine._kernel.pair_metrics`.

    ``paths`` and ``settings`` are batched (leading axis B); the pose at step k is
    ``evaluate(path, min(v·k·dt, L))`` as in the batch engine (``pose_at``; a ``file``
    family's rows read its ``shared`` table). ``half`` is static:
    :func:`half_width` of the whole settings table. Rows run one after another
    (``lax.map``; ``batch_size`` rows vmapped together), so each row's pruned band sets
    its own cost; shard rows over devices outside. No value table is stored. A row's
    rounds end at its path's end (:func:`_solve`'s ``at_end``: the outputs are those of
    the whole run; ``to_path_end=False`` runs every step, for the test that says so,
    tests/test_oracle_end.py, and for benchmarks).
    """
    dtype = paths.orientation.a0.dtype
    dt = jnp.asarray(dt, dtype)

    def one(row):
        path, st = row
        st = cast_floats(st, dtype)

        def pose_at(k):
            s, pose = path_pose(path, k, k.astype(dtype) * dt, st.tool_speed, shared)
            return pose, s

        def at_end(k):
            return path_at_end(path, k, k.astype(dtype) * dt, st.tool_speed, shared)

        return _solve(pose_at, steps, st, dt, dtype, half=half, refine=refine, block=block,
                      at_end=at_end if to_path_end else None)[0]

    return jax.lax.map(one, (paths, settings), batch_size=batch_size)
