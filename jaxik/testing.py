"""jaxik.testing: an independent NumPy implementation of the whole batch pass, for tests.

Not part of the product's computation: the tests (``tests/test_reference.py``) and the
step benchmark (the "vectorized NumPy" baseline) compare jaxik against it. It covers the
``fixed`` and ``relay`` methods.

``reference_batch(paths, settings, steps, dt)`` computes the same end-of-run metrics as
the JAX engine (:class:`jaxik.Metrics`, row ``i`` = path ``i`` under setting ``i``), but
is written from the specification rather than from the JAX code: docs/method.md for the
kinematics, the indicators and the relay rule, the docstrings of :mod:`jaxik.methods._relay`
(readings the paper leaves open) and :mod:`jaxik.engine._metrics` (metric definitions), and of
:mod:`jaxik.paths._geometry` (the meaning of the path fields). It is a Python loop over time with
NumPy arrays over the batch, in float64. It serves two purposes: tests compare it with
``simulate``/``batch_metrics`` (exact for counts, 1e-9 for reals), and the benchmark
uses it as the "vectorized NumPy" baseline.

Structure (different on purpose from the JAX code): vectors are kept as separate
``x, y, z`` component arrays of shape ``(B,)``; the three IK solutions of a step (at
``q7 − Δq7``, ``q7``, ``q7 + Δq7``) are one IK call on ``(3, B)`` arrays; the FK is a
product of batched 3×3 rotation matrices; emitted steps are known to form a prefix of
the run (a run only ever stops, never resumes), which the metrics use directly.
"""

from __future__ import annotations

import numpy as np

from jaxik.engine._metrics import DRIVE_SLACK, Metrics

PI = np.pi
# docs/method.md, "Inverse kinematics: formula (2), read": |sin q5| below ~1e-12 is the third singular position (q4 = 0);
# a reach excess of ~1e-12 (float64) is rounding, clipped, not flagged.
_SIN_Q5_EPS = 1e-12
_REACH_TOL = 1e-12
STOP_NONE, STOP_DEAD_END, STOP_UNREACHABLE = 0, 1, 2


# ---------------------------------------------------------------- helpers
def _np(x, B, tail=()):
    """A leaf as a float64/bool array of shape ``(B, *tail)`` (scalars are broadcast)."""
    a = np.asarray(x)
    if a.dtype.kind == "f":
        a = a.astype(np.float64)
    return np.broadcast_to(a, (B,) + tuple(tail))


def _wrap(x):
    """Angles to (−π, π]."""
    return PI - np.mod(PI - x, 2 * PI)


def _sgn(x):
    # docs/method.md, "Inverse kinematics: formula (2), read": sign(0) = +1.
    return np.where(x >= 0, 1.0, -1.0)


def _rot_x(t):
    c, s = np.cos(t), np.sin(t)
    o, z = np.ones_like(t), np.zeros_like(t)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def _rot_y(t):
    c, s = np.cos(t), np.sin(t)
    o, z = np.ones_like(t), np.zeros_like(t)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def _rot_z(t):
    c, s = np.cos(t), np.sin(t)
    o, z = np.ones_like(t), np.zeros_like(t)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


# ---------------------------------------------------------------- paths
class _PathEval:
    """Evaluates a batched jaxik.Path at arc lengths ``s`` of shape ``(B,)``."""

    def __init__(self, path, B):
        g = path.geometry
        self.planar = hasattr(g, "curvature")
        if self.planar:
            self.y0 = _np(g.y0, B)
            self.length = np.asarray(g.length, np.float64).reshape(B, -1)
            self.kappa = np.asarray(g.curvature, np.float64).reshape(B, -1)
            self.s0 = np.asarray(g.s0, np.float64).reshape(B, -1)
            self.p0 = np.asarray(g.p0, np.float64).reshape(B, -1, 2)
            self.h0 = np.asarray(g.h0, np.float64).reshape(B, -1)
            self.total = self.s0[:, -1] + self.length[:, -1]
        else:
            self.wp = np.asarray(g.waypoints, np.float64).reshape(B, -1, 3)
            self.s_table = np.asarray(g.s_table, np.float64).reshape(B, -1)
            self.total = self.s_table[:, -1]
        o = path.orientation
        self.a0 = _np(o.a0, B, (3,))
        self.b0 = _np(o.b0, B, (3,))
        n = _np(o.axis, B, (3,))
        self.n = n / np.linalg.norm(n, axis=-1, keepdims=True)
        self.angle = _np(o.angle, B)
        self.s_start = _np(o.s_start, B)
        self.s_end = _np(o.s_end, B)
        self.rows = np.arange(B)

    def point(self, s):
        s = np.clip(s, 0, self.total)
        if self.planar:
            return self._planar(s)
        return self._spline(s)

    def _planar(self, s):
        # The segment holding s: the last one whose start is <= s.
        K = self.s0.shape[1]
        j = np.clip(np.sum(self.s0 <= s[:, None], axis=1) - 1, 0, K - 1)
        i = self.rows
        kappa, h0 = self.kappa[i, j], self.h0[i, j]
        ds = np.clip(s - self.s0[i, j], 0, self.length[i, j])
        # Arc of curvature κ: the chord 2 sin(κ ds/2)/κ along the mean heading h0 + κ ds/2
        # (ds itself for a line); no cancellation for small κ.
        half = 0.5 * kappa * ds
        safe = np.where(kappa == 0, 1.0, kappa)
        chord = np.where(kappa == 0, ds, 2 * np.sin(half) / safe)
        x = self.p0[i, j, 0] + chord * np.cos(h0 + half)
        z = self.p0[i, j, 1] + chord * np.sin(h0 + half)
        return x, self.y0, z

    def _spline(self, s):
        # Arc length -> curve parameter u by linear interpolation of the table, then a
        # uniform Catmull-Rom segment with mirrored end tangents.
        M = self.s_table.shape[1]
        K = self.wp.shape[1]
        i = self.rows
        j = np.clip(np.sum(self.s_table <= s[:, None], axis=1) - 1, 0, M - 2)
        lo, hi = self.s_table[i, j], self.s_table[i, j + 1]
        gap = hi - lo
        frac = np.where(gap > 0, (s - lo) / np.where(gap > 0, gap, 1.0), 0.0)
        u = (j + frac) * (K - 1) / (M - 1)
        seg = np.clip(np.floor(u).astype(np.int64), 0, K - 2)
        tau = (u - seg)[:, None]
        P1, P2 = self.wp[i, seg], self.wp[i, seg + 1]
        P0 = np.where((seg > 0)[:, None], self.wp[i, np.maximum(seg - 1, 0)], 2 * P1 - P2)
        P3 = np.where((seg + 2 < K)[:, None], self.wp[i, np.minimum(seg + 2, K - 1)], 2 * P2 - P1)
        # Hermite form: tangents m1 = (P2 − P0)/2, m2 = (P3 − P1)/2.
        m1, m2 = 0.5 * (P2 - P0), 0.5 * (P3 - P1)
        t2, t3 = tau * tau, tau * tau * tau
        p = (2 * t3 - 3 * t2 + 1) * P1 + (t3 - 2 * t2 + tau) * m1 + (-2 * t3 + 3 * t2) * P2 + (t3 - t2) * m2
        return p[:, 0], p[:, 1], p[:, 2]

    def orientation(self, s):
        s = np.clip(s, 0, self.total)
        span = np.maximum(self.s_end - self.s_start, 1e-9)
        x = np.clip((s - self.s_start) / span, 0, 1)
        th = self.angle * np.sin(PI * x) ** 2
        # Rotation matrix about n by th (Rodrigues), applied to a0 and b0.
        n = self.n
        c, sn = np.cos(th)[:, None, None], np.sin(th)[:, None, None]
        K = np.zeros(n.shape[:-1] + (3, 3))
        K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -n[:, 2], n[:, 1], -n[:, 0]
        K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = n[:, 2], -n[:, 1], n[:, 0]
        R = c * np.eye(3) + sn * K + (1 - c) * n[:, :, None] * n[:, None, :]
        a = np.einsum("bij,bj->bi", R, self.a0)
        b = np.einsum("bij,bj->bi", R, self.b0)
        return a, b


# ---------------------------------------------------------------- kinematics
def ik(r, a, b, q7, L1, L2, L3, L4):
    """Formula (2) of the seed as read in docs/method.md, "Inverse kinematics: formula (2), read"; components broadcast together.

    ``r``, ``a``, ``b`` are ``(x, y, z)`` tuples of arrays. Returns ``(q1..q6)`` as a
    tuple of arrays (NaN where unreachable) and the reachable mask.
    """
    rx, ry, rz = r
    ax, ay, az = a
    bx, by, bz = b
    Wx = rx - q7 - L4 * ax
    Wy = ry - L4 * ay
    Wz = rz - L4 * az
    q1 = np.arctan2(-Wx, Wy)
    f1 = (Wz - L1) / L3
    f2 = -L2 / L3
    f3 = np.hypot(Wx, Wy) / L3
    g1, g2 = 2 * f1 * f2, 2 * f2 * f3
    g3 = 1 - f1**2 - f2**2 - f3**2
    h = np.hypot(g1, g2)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = g3 / h
    ok = (h > 0) & (np.abs(ratio) <= 1 + _REACH_TOL)
    ratio = np.where(ok, np.clip(ratio, -1, 1), 0.0)
    q2 = _wrap(np.arcsin(ratio) - np.arctan2(g2, g1))
    phi = np.arctan2(f1 + f2 * np.sin(q2), f3 + f2 * np.cos(q2))
    q3 = _wrap(phi - q2)
    s1, c1 = np.sin(q1), np.cos(q1)
    sp, cp = np.sin(phi), np.cos(phi)
    alpha = _wrap(np.arctan2(-ax, ay) - q1)
    sa = _sgn(alpha)
    q5 = sa * np.arccos(np.clip(-ax * s1 * cp + ay * c1 * cp + az * sp, -1, 1))
    s5 = np.sin(q5)
    k = az - sp * np.cos(q5)
    sing = np.abs(s5) < _SIN_Q5_EPS
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.clip((-ax * c1 - ay * s1) / np.where(sing, 1.0, s5), -1, 1)
    q4 = np.where(sing, 0.0, sa * _sgn(k * cp) * np.arccos(u))
    s4, c4 = np.sin(q4), np.cos(q4)
    cx = c1 * s4 + s1 * sp * c4
    cy = s1 * s4 - c1 * sp * c4
    cz = cp * c4
    # β = (c × b) · a
    beta = (cy * bz - cz * by) * ax + (cz * bx - cx * bz) * ay + (cx * by - cy * bx) * az
    q6 = _sgn(beta) * np.arccos(np.clip(bx * cx + by * cy + bz * cz, -1, 1))
    nan = np.where(ok, 0.0, np.nan)
    return tuple(qi + nan for qi in (q1, q2, q3, q4, q5, q6)), ok


def fk(q, q7, L1, L2, L3, L4):
    """The chain of docs/method.md, "Frames and forward kinematics", for a batch: ``q`` is ``(B, 6)``; returns ``r``, ``a`` as ``(B, 3)``."""
    B = q.shape[0]
    R = _rot_z(q[:, 0]) @ _rot_x(q[:, 1])
    p = np.stack([q7, np.zeros(B), L1 * np.ones(B)], -1) + L2[:, None] * R[:, :, 1]
    R = R @ _rot_x(q[:, 2])
    p = p + L3[:, None] * R[:, :, 1]
    R = R @ _rot_y(q[:, 3]) @ _rot_z(q[:, 4])
    p = p + L4[:, None] * R[:, :, 1]
    R = R @ _rot_y(q[:, 5])
    return p, R[:, :, 1]


# ---------------------------------------------------------------- the pass
def reference_batch(paths, settings, steps: int, dt: float) -> dict[str, np.ndarray]:
    """End-of-run metrics of row ``i`` = ``paths[i]`` under ``settings[i]``, in NumPy float64.

    Args:
        paths: a batched :class:`jaxik.Path` (leading axis B on every leaf).
        settings: a batched :class:`jaxik.Settings` (leading axis B; scalars broadcast).
        steps: T; step k is at time ``t = k·dt`` and arc length ``s = min(v·t, L)``
            with ``v = settings.tool_speed``.
        dt: the time step, s.

    Returns:
        A dict with the fields of :class:`jaxik.Metrics`, each an array with leading axis B.
    """
    B = int(np.shape(paths.orientation.angle)[0])
    T = int(steps)
    dt = float(dt)
    path = _PathEval(paths, B)
    arm, gen, drive, met = settings.arm, settings.gen, settings.drive, settings.metric
    L1, L2, L3, L4 = (_np(getattr(arm, n), B) for n in ("L1", "L2", "L3", "L4"))
    limit = np.concatenate([_np(arm.q_max, B, (6,)), _np(arm.q7_max, B)[:, None]], 1)  # (B, 7)
    J_th = _np(gen.J_th, B)
    q7_dot, dq7 = _np(gen.q7_dot, B), _np(gen.dq7, B)
    # The fixed method is the relay switched off (``gen.enabled`` is the pre-registry switch).
    enabled = _np(gen.enabled, B).astype(bool) & (getattr(settings, "method", "relay") != "fixed")
    ind_on = _np(gen.indicators, B, (6,)).astype(bool)
    drive_max = np.concatenate([_np(drive.omega_max, B, (6,)), _np(drive.v7_max, B)[:, None]], 1)
    rate = drive_max * dt
    jump_speed, band = _np(met.jump_speed, B), _np(met.reversal_band, B) * dt
    speed = _np(settings.tool_speed, B)
    offsets = np.array([0.0, 1.0, -1.0])[:, None]  # probes at q7, q7 + Δq7, q7 − Δq7

    # Generator state.
    q7 = np.zeros(B)
    stopped = np.zeros(B, bool)
    # Metric accumulators; "prev" is the previous emitted step (emitted steps are a prefix).
    n_em = np.zeros(B, np.int64)
    stop_reason = np.zeros(B, np.int64)
    stop_step = np.full(B, -1, np.int64)
    stop_time = np.zeros(B)
    s_done = np.zeros(B)
    prev = np.zeros((B, 7))
    prev_viol = np.zeros((B, 7), bool)
    jumps = np.zeros((B, 6), np.int64)
    reversals = np.zeros((B, 6), np.int64)
    last_dir = np.zeros((B, 6), np.int64)
    max_qdot = np.zeros((B, 6))
    limit_steps = np.zeros((B, 7), np.int64)
    limit_entries = np.zeros((B, 7), np.int64)
    max_ratio = np.zeros((B, 7))
    above = np.zeros((B, 6), np.int64)
    max_J = np.zeros((B, 6))
    travel = np.zeros(B)
    moving = np.zeros(B, np.int64)
    base_changes = np.zeros(B, np.int64)
    base_last = np.zeros(B, np.int64)
    max_q7 = np.zeros(B)
    q_act = np.zeros((B, 7))
    c_max = np.zeros(B)
    c_sq = np.zeros(B)
    o_max = np.zeros(B)
    s_last = np.full(B, -np.inf)
    path_time = np.zeros(B)
    max_q7dot = np.zeros(B)
    switches = np.zeros(B, np.int64)
    prev_moving = np.zeros(B, bool)

    for k in range(T):
        t = k * dt
        s = np.minimum(speed * t, path.total)
        rx, ry, rz = path.point(s)
        a, b = path.orientation(s)
        ax, ay, az = a[:, 0], a[:, 1], a[:, 2]
        bx, by, bz = b[:, 0], b[:, 1], b[:, 2]

        # --- three IK solutions and their indicators, one (3, B) call.
        base = q7 + offsets * dq7
        q, ok = ik((rx, ry, rz), (ax, ay, az), (bx, by, bz), base, L1, L2, L3, L4)
        q = np.stack(q, -1)  # (3, B, 6)
        J1 = np.maximum(np.max(np.abs(q) / limit[:, :6], axis=-1), np.abs(base) / limit[:, 6])
        J2 = (2 - np.sqrt(ax**2 + ay**2) - np.sqrt((rx - base) ** 2 + ry**2) / (L2 + L3 + L4)) / 2
        aq2, aq3, aq5 = np.abs(q[..., 1]), np.abs(q[..., 2]), np.abs(q[..., 4])
        J3 = (PI / 2 + aq2 - aq3) / PI
        J4 = 1 - 2 * aq5 / PI
        J5 = 1 - (aq3 + aq5) / PI
        J6 = 1 - 2 * aq3 / PI
        Jall = np.stack([J1, J2, J3, J4, J5, J6], -1)  # (3, B, 6)
        Jtot = np.max(np.where(ind_on, Jall, -np.inf), axis=-1)
        Jtot = np.where(ok, Jtot, np.inf)
        J, Jp, Jm = Jtot
        qk, okk, Jk = q[0], ok[0], Jall[0]

        # --- the relay (docs/method.md, "The q7 generator", steps 2-4; readings of jaxik.methods._relay).
        live = ~stopped
        unreachable = live & ~okk
        decide = live & okk & enabled & (J > J_th)
        better = np.minimum(Jp, Jm) < J
        dead = decide & ~better
        direction = np.where(decide & better, np.where(Jp <= Jm, 1, -1), 0)
        emit = live & okk
        reason = np.where(unreachable, STOP_UNREACHABLE, np.where(dead, STOP_DEAD_END, STOP_NONE))
        raised = reason != STOP_NONE
        stop_reason = np.where(raised, reason, stop_reason)
        stop_step = np.where(raised, k, stop_step)
        stop_time = np.where(raised, t, stop_time)
        stopped = stopped | raised

        # --- metrics of the emitted step k (only rows in `emit` change).
        cur = np.concatenate([np.where(emit[:, None], qk, 0.0), q7[:, None]], 1)
        first = emit & (n_em == 0)
        follow = emit & (n_em > 0)
        diff = cur - prev
        spd = np.abs(diff) / dt
        f6 = follow[:, None]
        jumps += f6 & (spd[:, :6] > jump_speed[:, None])
        d = np.where(diff[:, :6] > band[:, None], 1, np.where(diff[:, :6] < -band[:, None], -1, 0))
        d = np.where(f6, d, 0)
        reversals += (d != 0) & (last_dir != 0) & (d != last_dir)
        last_dir = np.where(d != 0, d, last_dir)
        max_qdot = np.where(f6, np.maximum(max_qdot, spd[:, :6]), max_qdot)

        ratio = np.abs(cur) / limit
        e7 = emit[:, None]
        viol = e7 & (ratio >= 1)
        limit_steps += viol
        limit_entries += viol & ~prev_viol
        prev_viol = np.where(e7, viol, prev_viol)
        max_ratio = np.where(e7, np.maximum(max_ratio, ratio), max_ratio)

        e6 = emit[:, None]
        above += e6 & (Jk > J_th[:, None])
        max_J = np.where(e6 & first[:, None], Jk, np.where(e6, np.maximum(max_J, Jk), max_J))

        step7 = np.where(follow, diff[:, 6], 0.0)
        travel += np.abs(step7)
        bdir = np.sign(step7).astype(np.int64)
        base_changes += (bdir != 0) & (base_last != 0) & (bdir != base_last)
        base_last = np.where(bdir != 0, bdir, base_last)
        moving += emit & (direction != 0)
        max_q7dot = np.where(follow, np.maximum(max_q7dot, spd[:, 6]), max_q7dot)
        mv = direction != 0
        switches += follow & (mv != prev_moving)
        prev_moving = np.where(emit, mv, prev_moving)
        # The path's own time: the last step whose arc length grew.
        path_time = np.where(s > s_last, t, path_time)
        s_last = np.maximum(s_last, s)
        max_q7 = np.where(emit, np.maximum(max_q7, np.abs(q7)), max_q7)

        # Rate-limited drives, starting on the first program.
        moved = q_act + np.clip(cur - q_act, -rate, rate)
        q_act = np.where(first[:, None], cur, np.where(e7, moved, q_act))
        r_act, a_act = fk(q_act[:, :6], q_act[:, 6], L1, L2, L3, L4)
        err = np.sqrt((r_act[:, 0] - rx) ** 2 + (r_act[:, 1] - ry) ** 2 + (r_act[:, 2] - rz) ** 2)
        gap = np.linalg.norm(a_act - a, axis=1)
        ori = 2 * np.arcsin(np.clip(gap / 2, 0, 1))
        err = np.where(emit, err, 0.0)
        ori = np.where(emit, ori, 0.0)
        c_max = np.maximum(c_max, err)
        c_sq += err * err
        o_max = np.maximum(o_max, ori)

        s_done = np.where(emit, s, s_done)
        prev = np.where(e7, cur, prev)
        n_em += emit
        q7 = q7 + direction * q7_dot * dt

    t_end = (T - 1) * dt
    s_end = np.minimum(speed * t_end, path.total)
    completed = stop_reason == STOP_NONE
    n = np.maximum(n_em, 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        progress = np.where(s_end > 0, s_done / s_end, 1.0)
    progress = np.where(n_em > 0, np.clip(progress, 0, 1), 0.0)
    stop_t = np.where(completed, t_end, stop_time)
    rate_time = np.maximum(np.minimum(path_time, stop_t), dt)
    rev_rate = reversals / rate_time[:, None]
    clean = completed & (jumps.sum(1) == 0) & (limit_steps.sum(1) == 0)
    smooth = clean & (rev_rate <= _np(met.max_reversal_rate, B)[:, None]).all(1)
    speeds = np.concatenate([max_qdot, max_q7dot[:, None]], 1)
    drivable = smooth & (speeds <= drive_max * (1 + DRIVE_SLACK)).all(1) & (c_max <= _np(met.contour_tol, B))
    out = dict(
        completed=completed,
        clean=clean,
        smooth=smooth,
        drivable=drivable,
        path_time=path_time,
        reversal_rate=rev_rate,
        max_q7dot=max_q7dot,
        base_switches=switches,
        base_switch_rate=switches / rate_time,
        stop_reason=stop_reason,
        stop_step=np.where(completed, -1, stop_step),
        stop_time=stop_t,
        progress=progress,
        n_emitted=n_em,
        jumps=jumps,
        reversals=reversals,
        max_qdot=max_qdot,
        limit_steps=limit_steps,
        limit_entries=limit_entries,
        max_limit_ratio=max_ratio,
        time_above=above * dt,
        max_J=max_J,
        base_travel=travel,
        base_moving_fraction=moving / n,
        base_direction_changes=base_changes,
        max_abs_q7=max_q7,
        contour_max=c_max,
        contour_rms=np.sqrt(c_sq / n),
        orientation_max=o_max,
    )
    assert set(out) == set(Metrics._fields), set(out) ^ set(Metrics._fields)
    return {f: out[f] for f in Metrics._fields}
