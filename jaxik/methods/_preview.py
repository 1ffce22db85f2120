"""The preview generator: a receding-horizon DP over the program path ahead (issue 20).

docs/method.md, "The preview generator" (the definition, its parameters and why it is
causal). Every ``replan`` steps the generator looks ``horizon`` seconds ahead along the
known program path and chooses the base motion of the next ``replan`` steps among the
relay's three, −q̇7*, 0, +q̇7*, by a DP over the oracle's grid seen every ``m`` steps
(:func:`plan`): the longest clean continuation first, then the least soft peak of J. The
stops are the relay's (unreachable; a dead end where no move keeps even the window's first
sample clean).

Costs, and why the code is shaped so (the batch kernel vmaps :func:`update` over a tile's
rows): the decision schedule ``k % replan == 0`` is the same for every row of a batch (the
engine's :class:`jaxik.core._program.Ahead` carries the unbatched ``k``), so the DP is a
branch taken every ``replan`` steps, not a mask computed at every step; the window's IK is
one nested vmap over (sample, cell), whose pose-only half is computed once per sample; the
DP works joint by joint on (sample, cell) arrays. A plan costs ``samples·cells + 3·CHECKS``
IK solutions and indicators (:func:`ik_per_step`); benchmarks/README.md, "The preview
generator", measures the step against the relay's.

The run's ``J_hold`` / ``J_plus`` / ``J_minus`` are the predicted peak J (the highest J on
the best clean continuation) of holding / moving + / moving − over the window at the last
decision, ``+inf`` where that move cannot keep the window clean.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from jaxik.core._params import Settings, cast_floats
from jaxik.core._program import STOP_DEAD_END, STOP_NONE, STOP_UNREACHABLE, Ahead, GeneratorOutput, Pose, probe
from jaxik.core._registry import FLOAT_DTYPES, Method
from jaxik.core._schema import Range, check, closed, param

# The first moves, in the order a tie prefers them: hold, then +x (the relay's tie), then −x.
MOVES = (0, 1, -1)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class PreviewParams:
    """The preview generator's own parameters (``window`` and ``replan`` are static: they
    set the window's shape and the decision schedule)."""

    horizon: Float[Array, "*batch"] | float = param(4.0, range=closed(0.0, 60.0), unit="s",
                                                    doc="look-ahead along the program path at each decision")
    window: int = param(4, kind="int", range=closed(1, 200), static=True,
                        doc="samples of the path in the look-ahead, the DP's stages (static: a kernel per value)")
    far: int = param(8, kind="int", range=closed(0, 200), static=True,
                     doc="samples beyond the window's, twice as far apart on cells twice as wide (static; needs an even window)")
    replan: int = param(15, kind="int", range=closed(1, 10_000), static=True,
                        doc="steps between decisions, which keep their motion in between (static)")
    softness: Float[Array, "*batch"] | float = param(0.03, range=Range(0.0, 1.0, lo_open=True),
                                                doc="temperature τ of the soft peak of J over the window")
    floor: Float[Array, "*batch"] | float = param(0.9, range=closed(0.0, 1.0), unit="",
                                                  doc="J below it costs nothing more than J at it (hold while J stays below)")
    drive_weight: Float[Array, "*batch"] | float = param(0.1, range=closed(0.0), unit="",
                                                  doc="weight of the drives' speed limits in the cost of a move")
    terminal: Float[Array, "*batch"] | float = param(3.0, range=closed(0.0), unit="",
                                                     doc="weight of the terminal term, the last sample's J without the floor (margin)")

    def __post_init__(self):
        for name in ("window", "far", "replan"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, (bool, np.bool_)):
                raise ValueError(f"PreviewParams.{name} must be an integer, got {v!r}")
        # The far cells lie at even offsets (2w wide): only after an even number of near
        # samples do they hold both the base held still and the base at full speed since the
        # decision (offset window + 2j). After an odd window full speed is off the grid, and
        # the DP steers into dead ends (measured on seed 11's spline paths, 3 s horizons:
        # recall 0.77-0.80 with window 9 or 11, 0.985 with 10 or 12).
        if self.far and self.window % 2:
            raise ValueError(f"PreviewParams.window must be even when far > 0 (the far cells lie at even offsets), "
                             f"got window={self.window}, far={self.far}")
        check(self)


class PreviewState(NamedTuple):
    q7: Float[Array, ""]
    stopped: Bool[Array, ""]
    direction: Int[Array, ""]  # the move chosen at the last decision, kept until the next
    peaks: Float[Array, "3"]  # predicted peak J of moving 0, +, − (MOVES) at the last decision


def init(dtype=jnp.float32, q7_0=0.0) -> PreviewState:
    return PreviewState(q7=jnp.asarray(q7_0, dtype), stopped=jnp.asarray(False),
                        direction=jnp.asarray(0, jnp.int32), peaks=jnp.full(3, jnp.nan, dtype))


def coarse_step(params: PreviewParams, dt) -> Int[Array, ""]:
    """``m``: steps between two samples of the window, ``round(horizon / ((window + 2·far)·dt))``
    (at least 1): the far samples are ``2m`` apart."""
    m = jnp.round(jnp.asarray(params.horizon) / ((params.window + 2 * params.far) * jnp.asarray(dt)))
    return jnp.maximum(m, 1).astype(jnp.int32)


def lookahead(settings: Settings, dt) -> Int[Array, ""]:
    """How far ahead the step reads the program (steps): the window's last sample."""
    p = settings.params
    return (p.window + 2 * p.far) * coarse_step(p, dt)


def layout(params: PreviewParams):
    """The window's samples and cells (static): each sample's time (in units of ``m``) and
    its cells' offsets from ``q7_k`` (in units of the cell ``w = q̇7*·m·dt``). The near samples
    1..window lie ``1`` apart on cells ``w`` wide; the far ones, ``2`` apart on cells ``2w`` wide,
    so that the base still moves at most one cell per sample; every sample has the same band
    of ``2·half + 1`` cells."""
    n, f = params.window, params.far
    half = max(n, (n + 2 * f + 1) // 2 if f else 0)
    band = np.arange(-half, half + 1)
    times = np.concatenate([np.arange(1, n + 1), n + 2 * np.arange(1, f + 1)])
    offsets = np.stack([band] * n + [2 * band] * f)
    return times, offsets, half


# Points at which a decision checks the steps it keeps its move for (see plan).
CHECKS = 3


def ik_per_step(window, far, replan) -> float:
    """IK solutions (each with its indicators) per step: the program's, plus a plan's every
    ``replan`` steps, ``samples·cells`` over the window and ``3·CHECKS`` for the steps up to
    the next decision (:func:`plan`). The relay's: at most 3 (its program and its J± probes)."""
    times, _, half = layout(PreviewParams(window=int(window), far=int(far), replan=int(replan)))
    return 1.0 + (len(times) * (2 * half + 1) + 3 * CHECKS) / float(replan)


class Plan(NamedTuple):
    direction: Int[Array, ""]
    peaks: Float[Array, "3"]  # MOVES order
    dead_end: Bool[Array, ""]


def plan(q7, q_here, ahead: Ahead, settings: Settings, dt, params: PreviewParams) -> Plan:
    """The DP over the window from ``q7`` (the module docstring): the move to take now."""
    dtype = q7.dtype
    gen, arm = settings.gen, settings.arm
    n_near = params.window
    times, offsets, half = layout(params)
    S, cells = len(times), 2 * half + 1
    m = coarse_step(params, dt)
    span = m.astype(dtype) * dt  # seconds between two near samples
    w = gen.q7_dot * span  # their cell width: the base's travel between them
    inf = jnp.asarray(jnp.inf, dtype)
    floor_cost = jnp.exp((params.floor - 1) / params.softness)
    q7c = q7 + jnp.asarray(offsets, dtype) * w  # (S, cells)
    # The barrier keeps XLA from fusing the path's evaluation into the IK of every cell
    # (measured: 92 against 53 µs a plan per row without it).
    poses = jax.lax.optimization_barrier(jax.vmap(ahead.pose)(jnp.asarray(times, jnp.int32) * m))
    # Every sample's cells in one nested vmap, so that the pose-only part of the IK is
    # shared by a sample's cells (a gather of poses per cell computes it per cell: ~2x
    # slower). The band is the whole window's at every sample; the cells beyond a sample's
    # reach are never on a sequence from q7_k, and computing only the reachable ones (in
    # blocks of samples) cost as much in the batch kernel as it saved (measured).
    grid = jax.vmap(jax.vmap(probe, in_axes=(None, 0, None, None)), in_axes=(0, 0, None, None))
    q, ok, _, Jt = grid(poses, q7c, arm, gen)  # (S, cells, ...)
    # Joint by joint on (sample, cell) arrays from here: a size-6 minor axis does not vectorize.
    qj = tuple(q[..., j] for j in range(6))
    cost = jnp.where(_clean(qj, ok, q7c, arm), jnp.exp((jnp.maximum(Jt, params.floor) - 1) / params.softness), inf)

    def move(a, b, hop):
        # A move between two samples is clean unless it surely holds a jump: some joint's
        # mean speed over it exceeds the jump speed, or q5 changes sign (the IK's wrist flips
        # branch: q4 and q6 then jump by π, however smooth the rest of the motion; measured,
        # such a flip hid behind fast smooth motion of q4 at 8.6 rad/s mean over 0.2 s). Its
        # cost: the mean joint speeds as a fraction of the drives' limits enter the soft peak
        # as an indicator does (weight ``drive_weight``; only the excess over the floor costs).
        ok = (a[4] >= 0) == (b[4] >= 0)
        ratio = jnp.zeros_like(a[0])
        for j in range(6):
            dq = jnp.abs(a[j] - b[j])
            ok = ok & (dq <= settings.metric.jump_speed * hop)  # False for NaN (an unreachable end)
            ratio = jnp.maximum(ratio, dq / (settings.drive.omega_max[j] * hop))
        x = jnp.clip(ratio, params.floor, 1 + 3 * params.softness)
        return ok, jnp.where(ok, params.drive_weight * (jnp.exp((x - 1) / params.softness) - floor_cost), 0)

    # The moves into sample i + 1 from each cell of sample i, by successor (3, S - 1, cells):
    # to d + MOVES[t] on the same band, and, from the last near sample to the first far one,
    # to the far cells 2j with |2j − d| <= 2 (what the base reaches in 2m steps).
    succ = _successors(params)  # (3, S - 1, cells) cell indices into sample i + 1, -1: none
    nxt = tuple(x[1:] for x in qj)
    take = jnp.maximum(jnp.asarray(succ), 0)
    rows = jnp.arange(S - 1)[None, :, None]
    hop = jnp.asarray(np.diff(times), dtype)[None, :, None] * span
    ok_move, move_cost = move(tuple(x[:-1][None] for x in qj), tuple(x[rows, take] for x in nxt), hop)
    ok_move = ok_move & (jnp.asarray(succ) >= 0)
    dist = jnp.asarray(np.abs(np.take_along_axis(offsets[1:][None].repeat(3, 0), np.maximum(succ, 0), -1)
                              - offsets[:-1][None]) * (succ >= 0), dtype)  # cells of w moved

    # The longest clean continuation first, then the least cost W, as one key
    # K = W + (S − L)·B (L samples kept clean; B above any W of a clean sequence, whose
    # samples cost at most 1 each, its moves at most drive_weight·e^3 each and its terminal
    # term at most ``terminal``), so one min per move decides. Among sequences of equal
    # cost, the one that moves earliest (then least): a move of one cell w into sample n
    # costs n·eps, far below any difference of J above the floor (1e-5 of one sample's least
    # cost) and above the rounding of W. Waiting to move until the last sample that allows
    # it leaves no margin between the samples: on seed 0's spline paths (the default
    # otherwise) recall 0.84 without this term, 0.98 with it.
    eps = 1e-5 * floor_cost
    B = (S + CHECKS) * (2 + params.terminal + params.drive_weight * jnp.exp(3.0))
    dead = S * B

    def stage(carry, xs):
        # Backward over the samples: K and the peak J along the best continuation, per cell.
        K, P = carry  # of sample i + 1
        c, J, okm, mc, nx, dd, i = xs  # of sample i: its cost, J, moves, their costs, successors, cells moved
        bK, bP = jnp.full(cells, dead, dtype), jnp.full(cells, -inf, dtype)
        for t in range(3):  # a tie keeps the straighter continuation (successor 0)
            kt = jnp.where(okm[t], K[nx[t]] + mc[t] + dd[t] * (i + 1) * eps, dead)
            better = kt < bK
            bK, bP = jnp.where(better, kt, bK), jnp.where(better, P[nx[t]], bP)
        # No clean continuation: bK = dead = (S − 0)·B, so K = c + (S − 1)·B (L = 1).
        alive = c < inf
        return (jnp.where(alive, bK - B + c, dead), jnp.where(alive, jnp.maximum(bP, J), inf)), None

    last = cost[-1] < inf
    # The terminal term keeps margin where the window ends: the last sample's J counts again,
    # ``terminal`` times, without the floor, so that among otherwise equal sequences the one
    # ending farthest from trouble wins (measured on seed 1's spline paths: recall 0.80 with
    # the floor on this term too, 0.97 without).
    margin = params.terminal * jnp.exp((Jt[-1] - 1) / params.softness)
    carry0 = (jnp.where(last, (cost[-1] + margin) + (S - 1) * B, dead), jnp.where(last, Jt[-1], inf))
    xs = (cost[:-1], Jt[:-1], ok_move.swapaxes(0, 1), move_cost.swapaxes(0, 1), take.swapaxes(0, 1),
          dist.swapaxes(0, 1), jnp.arange(1, S))
    (K1, P1), _ = jax.lax.scan(stage, carry0, xs, reverse=True)
    # The first moves: from the current cell to sample 1's cells 0, +1, -1 (MOVES), and the
    # steps until the next decision, which keep that move, checked at CHECKS points: the
    # samples are m steps apart, and a spike of J between now and the first one would go
    # unseen (measured: the pose out of reach 2 steps after a decision whose first sample,
    # 20 steps ahead, was clean, on 2 of seed 0's 104 feasible spline paths).
    first = jnp.asarray([half + mv for mv in MOVES])
    mv = jnp.asarray(MOVES, dtype)
    ok_first, cost_first = move(tuple(x[0, first] for x in qj), q_here, span)
    at = np.asarray([round((c + 1) * params.replan / CHECKS) for c in range(CHECKS)])
    seg_q7 = q7 + jnp.asarray(at[:, None], dtype) * mv * (gen.q7_dot * dt)  # (CHECKS, 3)
    seg = jax.lax.optimization_barrier(jax.vmap(ahead.pose)(jnp.asarray(at, jnp.int32)))
    qs, oks, _, Js = grid(seg, seg_q7, arm, gen)
    qs = tuple(qs[..., j] for j in range(6))
    ok_seg = jnp.all(_clean(qs, oks, seg_q7, arm), axis=0)
    cost_seg = 0
    for c in range(CHECKS):
        prev = q_here if c == 0 else tuple(x[c - 1] for x in qs)
        ok_seg = ok_seg & move(tuple(x[c] for x in qs), prev, float(at[c] - (at[c - 1] if c else 0)) * dt)[0]
        cost_seg = cost_seg + jnp.exp((jnp.maximum(Js[c], params.floor) - 1) / params.softness)
    K = jnp.where(ok_first & ok_seg, (K1[first] + cost_first + jnp.where(ok_seg, cost_seg, 0))
                  + jnp.abs(mv) * eps, dead)
    # argmin takes the first of equals (MOVES order: hold, then +x as the relay's tie, then −x).
    return Plan(direction=jnp.asarray(MOVES, jnp.int32)[jnp.argmin(K)], peaks=jnp.where(K < B, P1[first], inf),
                dead_end=jnp.min(K) >= dead)


def _clean(qj, ok, q7c, arm):
    """A cell is clean as the oracle judges a step: reachable, |q_i| < q_i,max, |q7| < q7,max."""
    clean = ok & ~(jnp.abs(q7c) / arm.q7_max >= 1)
    for j in range(6):
        clean = clean & (jnp.abs(qj[j]) < arm.q_max[j])
    return clean


def _successors(params: PreviewParams) -> np.ndarray:
    """Cell indices (3, samples − 1, cells) of each cell's successors in the next sample, -1
    where none: the cells the base reaches by then (d + MOVES[t] between samples of one
    kind; from the last near sample's cell d to the first far sample's cells 2j with
    |2j − d| <= 2), the nearest first, then +x before −x (a tie keeps the straighter one)."""
    times, offsets, half = layout(params)
    S, cells = len(times), 2 * half + 1
    out = np.full((3, S - 1, cells), -1, np.int64)
    for i in range(S - 1):
        reach = times[i + 1] - times[i]  # the base's travel to the next sample, in cells w
        for c in range(cells):
            cand = [k for k in range(cells) if abs(offsets[i + 1, k] - offsets[i, c]) <= reach]
            cand.sort(key=lambda k: (abs(offsets[i + 1, k] - offsets[i, c]), -offsets[i + 1, k]))
            out[:len(cand), i, c] = cand
    return out


def update(state: PreviewState, pose: Pose, settings: Settings, dt, ahead: Ahead):
    """One step of the preview generator for one pose, one setting (``settings.params``)."""
    dtype = state.q7.dtype
    settings = cast_floats(settings, dtype)
    gen, params = settings.gen, settings.params
    dt = jnp.asarray(dt, dtype)
    q7 = state.q7
    q, ok, J, Jt = probe(pose, q7, settings.arm, gen)
    active = gen.enabled & ~state.stopped & ok
    decide = ahead.k % params.replan == 0
    fresh = jax.lax.cond(decide, lambda: plan(q7, q, ahead, settings, dt, params),
                         lambda: Plan(state.direction, state.peaks, jnp.asarray(False)))
    dead_end = active & decide & fresh.dead_end
    direction = jnp.where(active & ~dead_end, fresh.direction, 0).astype(jnp.int32)
    unreachable = ~state.stopped & ~ok
    stop_reason = jnp.where(unreachable, STOP_UNREACHABLE,
                            jnp.where(dead_end, STOP_DEAD_END, STOP_NONE)).astype(jnp.int32)
    stopped = state.stopped | (stop_reason != STOP_NONE)
    peaks = fresh.peaks
    out = GeneratorOutput(
        q=q, q7=q7, reachable=ok, J=J, J_total=Jt, J_plus=peaks[1], J_minus=peaks[2],
        direction=direction, emitted=~state.stopped & ok, stop_reason=stop_reason, stopped=stopped,
        J_hold=peaks[0],
    )
    new = PreviewState(q7=q7 + direction.astype(dtype) * gen.q7_dot * dt, stopped=stopped,
                       direction=direction, peaks=peaks)
    return new, out


PREVIEW = Method(
    "preview",
    "The preview generator: every replan steps, a DP over the program path's next horizon seconds "
    "chooses the base motion −q̇7*, 0 or +q̇7* (jaxik.methods._preview); J_hold / J_plus / J_minus are "
    "the predicted peak J of holding / moving + / moving − over the window.",
    params=PreviewParams, init=init, update=update, lookahead=lookahead,
    legacy_fusion=FLOAT_DTYPES)

__all__ = ["PREVIEW", "PreviewParams", "PreviewState", "ik_per_step", "init", "lookahead", "plan", "update"]
