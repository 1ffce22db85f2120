"""The q7 generator: the relay rule of the seed's fig. 7 (docs/method.md, "The q7 generator")
and the readings documented in jaxik.methods._relay, on constructed poses.

Each case states why the pose produces it and checks the preconditions (the J values)
before the decision, so a change of the indicators cannot silently turn a case into
another one. A randomized test then checks the rule itself against an independent
evaluation (IK + indicators + combine at q7 and q7 ± Δq7) on thousands of poses and
settings at once (vmapped over a batched GeneratorParams).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxik
from jaxik.methods import _relay as G

ARM = jaxik.ArmParams()
DT = 0.01
ONLY = lambda *i: np.isin(np.arange(6), i)  # noqa: E731  (indicator masks, 0-based)
_update = jax.jit(G.update)


def step(r, a=(0, 1.0, 0), b=(0, 0, 1.0), q7=0.0, stopped=False, dt=DT, **gen):
    """One update in float64 from a fresh (or stopped) state."""
    with jax.enable_x64(True):
        state = G.GeneratorState(q7=jnp.asarray(q7, jnp.float64), stopped=jnp.asarray(stopped))
        pose = G.Pose(np.asarray(r, float), np.asarray(a, float), np.asarray(b, float))
        new, out = _update(state, pose, ARM, jaxik.GeneratorParams(**gen), dt)
        return jax.tree.map(np.asarray, new), jax.tree.map(np.asarray, out)


def pose_of(q, q7=0.0):
    with jax.enable_x64(True):
        return tuple(np.asarray(x) for x in jaxik.fk(np.asarray(q, float), q7, ARM))


def test_stop_codes():
    assert (G.STOP_NONE, G.STOP_DEAD_END, G.STOP_UNREACHABLE) == (0, 1, 2)
    assert jaxik.STOP_REASONS == ("none", "dead end", "unreachable")


def test_hover_below_threshold():
    """q = (0.2, 0.3, −1.2, 0.3, 0.8, 0.2): J = max(J1 = 1.2/(π/2) = 0.764, ...) <= 0.9."""
    r, a, b = pose_of([0.2, 0.3, -1.2, 0.3, 0.8, 0.2], q7=0.5)
    new, out = step(r, a, b, q7=0.5)
    assert out.J_total <= 0.9 and out.J_total == pytest.approx(1.2 / (np.pi / 2), abs=1e-9)
    np.testing.assert_allclose(out.q, [0.2, 0.3, -1.2, 0.3, 0.8, 0.2], atol=1e-9)
    assert out.direction == 0 and out.emitted and not out.stopped and out.stop_reason == G.STOP_NONE
    assert new.q7 == 0.5 and out.q7 == 0.5 and not new.stopped
    # The probes were still evaluated (the rule needs them only above J_th).
    assert np.isfinite(out.J_plus) and np.isfinite(out.J_minus)


def test_hover_exactly_at_threshold():
    """J <= J_th hovers, J > J_th does not: J_th set to the pose's own J."""
    r, a, b = pose_of([0.2, 0.3, -1.2, 0.3, 0.8, 0.2])
    _, out = step(r, a, b)
    new, out2 = step(r, a, b, J_th=float(out.J_total))
    assert out2.direction == 0 and new.q7 == 0.0
    _, out3 = step(r, a, b, J_th=float(np.nextafter(out.J_total, -1)))
    assert out3.direction != 0


def test_move_minus():
    """Tool to the +x side: r = (0.8, 0.5, 0.6). J = J1 = |q3|/(π/2) = 1.091 (elbow bent
    past its limit); moving the base away (−x) stretches the arm, so J− < J < J+."""
    new, out = step([0.8, 0.5, 0.6])
    assert out.J_total > 0.9
    assert out.J_minus < out.J_total < out.J_plus
    assert out.direction == -1 and out.emitted and not out.stopped
    assert new.q7 == pytest.approx(-0.3 * DT, abs=1e-15)  # q7 − q̇7*·dt


def test_move_plus_mirror_image():
    """The mirror image r = (−0.8, 0.5, 0.6): the same J, J+ and J− swapped, move +."""
    new, out = step([-0.8, 0.5, 0.6])
    _, ref = step([0.8, 0.5, 0.6])
    assert out.J_total == pytest.approx(ref.J_total, abs=1e-12)
    assert out.J_plus == pytest.approx(ref.J_minus, abs=1e-12)
    assert out.J_minus == pytest.approx(ref.J_plus, abs=1e-12)
    assert out.direction == 1 and new.q7 == pytest.approx(0.3 * DT, abs=1e-15)


def test_move_uses_q7_dot_and_dt():
    new, out = step([1.8, 0.5, 0.6], q7=1.0, q7_dot=0.7, dt=0.05)  # the same pose relative to the base
    assert out.direction == -1 and new.q7 == pytest.approx(1.0 - 0.7 * 0.05, abs=1e-15)
    assert out.q7 == 1.0  # the emitted program is at q7_k, the move applies from k + 1


def test_tie_moves_plus():
    """J2 only, tool on the column's vertical plane below the base, a vertical: J2 is
    maximal where r_x = q7 and falls symmetrically both ways, so J+ == J− < J exactly.
    The documented tie-break moves towards +x."""
    new, out = step([0.0, 0.3, 1.2], a=(0, 0, 1.0), b=(0, 1.0, 0), J_th=0.3, indicators=ONLY(1))
    # J2 = (2 − 0 − 0.3/1.5)/2 = 0.9
    assert out.J_total == pytest.approx(0.9, abs=1e-12)
    assert out.J_plus == out.J_minus < out.J_total
    assert out.direction == 1 and new.q7 == pytest.approx(0.3 * DT, abs=1e-15)


def test_dead_end_stops_and_emits():
    """J6 only (the reach boundary), tool straight ahead (x* − q7 = 0) with the elbow bent:
    the base already sits where the arm is most bent, so both probes stretch it and raise
    J6; J = 0.1525 > J_th = 0.1: a dead end. The step is emitted, the run stops at it."""
    new, out = step([0.0, 1.2, 0.45], J_th=0.1, indicators=ONLY(5))
    assert out.J_total > 0.1
    assert out.J_plus == out.J_minus > out.J_total
    assert out.stop_reason == G.STOP_DEAD_END and out.stopped and new.stopped
    assert out.emitted and out.reachable and np.isfinite(out.q).all()
    assert out.direction == 0 and new.q7 == 0.0


def test_dead_end_at_the_reach_boundary():
    """W straight ahead at 1.39999 m from the shoulder (reach 1.4): moving either way by
    Δq7 = 0.01 puts it out of reach, J± = +inf, so no move helps: a dead end (not an
    unreachable stop: this step itself has a program)."""
    new, out = step([0.0, 1.39999 + 0.1, 0.4])
    assert out.reachable and out.J_total > 0.9
    assert out.J_plus == np.inf and out.J_minus == np.inf
    assert out.stop_reason == G.STOP_DEAD_END and out.emitted and new.stopped


def test_unreachable_probe_counts_as_inf():
    """J6 only; W along +x at 1.399 m from the shoulder: the −x probe is out of reach
    (J− = +inf), the +x probe is less stretched (J6 lower): move +."""
    new, out = step([1.399 + 0.1, 0.0, 0.4], a=(1.0, 0, 0), b=(0, 0, 1.0), J_th=0.5, indicators=ONLY(5))
    assert out.reachable and out.J_total > 0.5
    assert out.J_minus == np.inf and np.isfinite(out.J_plus) and out.J_plus < out.J_total
    assert out.direction == 1 and new.q7 == pytest.approx(0.3 * DT, abs=1e-15)


@pytest.mark.parametrize("enabled", [True, False])
def test_unreachable_stops_without_emitting(enabled):
    """Out of reach at q7_k: no program to emit; the run stops, reason "unreachable",
    with the generator on or off."""
    new, out = step([0.0, 3.0, 0.4], enabled=enabled)
    assert not out.reachable and not out.emitted
    assert out.stop_reason == G.STOP_UNREACHABLE and out.stopped and new.stopped
    assert np.isnan(out.q).all() and out.J_total == np.inf
    assert out.direction == 0 and new.q7 == 0.0


@pytest.mark.parametrize("r", [[0.8, 0.5, 0.6], [-0.8, 0.5, 0.6], [0.0, 1.2, 0.45]])
def test_fixed_base_never_moves_or_dead_ends(r):
    """enabled=False is the seed's fixed base: same J, no move, no dead end, emitted."""
    ind = ONLY(5) if r[0] == 0 else np.ones(6, bool)
    j_th = 0.1 if r[0] == 0 else 0.9
    _, on = step(r, J_th=j_th, indicators=ind)
    assert on.direction != 0 or on.stop_reason == G.STOP_DEAD_END  # the generator would act
    new, out = step(r, J_th=j_th, indicators=ind, enabled=False, q7=0.25)
    assert out.direction == 0 and out.stop_reason == G.STOP_NONE and not out.stopped
    assert out.emitted and new.q7 == 0.25


@pytest.mark.parametrize("r", [[0.8, 0.5, 0.6], [0.0, 3.0, 0.4], [0.0, 1.2, 0.45]])
def test_after_a_stop_the_generator_holds(r):
    """Once stopped: nothing is emitted, no new stop is raised, q7 stays, stopped stays."""
    new, out = step(r, q7=0.37, stopped=True, J_th=0.1)
    assert not out.emitted and out.stopped and new.stopped
    assert out.stop_reason == G.STOP_NONE
    assert out.direction == 0 and new.q7 == 0.37 and out.q7 == 0.37


def test_outputs_are_the_probes():
    """q, J at q7_k and J± are the IK/indicators/combine at q7_k and q7_k ± Δq7."""
    r, a, b = np.array([0.8, 0.5, 0.6]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0])
    gen = dict(dq7=0.05, indicators=ONLY(0, 2, 5))
    _, out = step(r, a, b, q7=0.2, **gen)
    with jax.enable_x64(True):
        for x7, want in ((0.2, out.J_total), (0.25, out.J_plus), (0.15, out.J_minus)):
            q, ok = jaxik.ik(r, a, b, x7, ARM)
            J = jaxik.indicators(q, r, a, x7, ARM)
            assert float(jaxik.combine_indicators(J, gen["indicators"], ok)) == pytest.approx(float(want), abs=1e-12)
            if x7 == 0.2:
                np.testing.assert_allclose(out.q, q, atol=1e-12)
                np.testing.assert_allclose(out.J, J, atol=1e-12)


def test_state_init_and_dtypes():
    s = G.init(0.5, jnp.float32)
    assert s.q7.dtype == jnp.float32 and float(s.q7) == 0.5 and not bool(s.stopped)
    pose = G.Pose(*(np.asarray(x, np.float32) for x in ([0.8, 0.5, 0.6], [0, 1, 0], [0, 0, 1])))
    new, out = _update(s, pose, ARM, jaxik.GeneratorParams(), DT)
    assert new.q7.dtype == out.q.dtype == out.J.dtype == out.J_total.dtype == jnp.float32
    assert out.direction.dtype == jnp.int32 and out.stop_reason.dtype == jnp.int32
    assert int(out.direction) == -1  # the same decision as in float64


# ---------------------------------------------------------------- the rule, at random
def _random_cases(rng, n):
    r = np.stack([rng.uniform(-1.8, 1.8, n), rng.uniform(-0.3, 1.8, n), rng.uniform(-0.8, 1.8, n)], 1)
    a = rng.normal(size=(n, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(a, rng.normal(size=(n, 3)))
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    q7 = rng.uniform(-1, 1, n)
    gen = jaxik.GeneratorParams(
        J_th=rng.uniform(0, 1, n), q7_dot=rng.uniform(0, 1, n), dq7=rng.uniform(1e-3, 0.1, n),
        enabled=rng.random(n) < 0.8, indicators=rng.random((n, 6)) < 0.7,
    )
    stopped = rng.random(n) < 0.1
    return r, a, b, q7, gen, stopped


def test_rule_on_random_poses_and_settings():
    rng = np.random.default_rng(0)
    n = 3000
    r, a, b, q7, gen, stopped = _random_cases(rng, n)
    with jax.enable_x64(True):
        state = G.GeneratorState(q7=jnp.asarray(q7), stopped=jnp.asarray(stopped))
        new, out = jax.jit(jax.vmap(G.update, in_axes=(0, 0, None, 0, None)))(
            state, G.Pose(r, a, b), ARM, gen, DT)
        new, out = jax.tree.map(np.asarray, (new, out))

        # Independent evaluation of the three probes (the public per-sample functions).
        @jax.jit
        def _probe(x7):
            q, ok = jax.vmap(jaxik.ik, in_axes=(0, 0, 0, 0, None))(r, a, b, x7, ARM)
            J = jax.vmap(jaxik.indicators, in_axes=(0, 0, 0, 0, None))(q, r, a, x7, ARM)
            return q, ok, J, jax.vmap(jaxik.combine_indicators)(J, gen.indicators, ok)

        def probe(x7):
            return tuple(np.asarray(x) for x in _probe(x7))

        q, ok, J, Jt = probe(q7)
        _, _, _, Jp = probe(q7 + gen.dq7)
        _, _, _, Jm = probe(q7 - gen.dq7)
    np.testing.assert_array_equal(out.reachable, ok)
    np.testing.assert_allclose(out.q, q, atol=1e-9)
    np.testing.assert_allclose(out.J, J, atol=1e-9)
    for got, want in ((out.J_total, Jt), (out.J_plus, Jp), (out.J_minus, Jm)):
        np.testing.assert_allclose(got, want, atol=1e-9)
    # The rule, from the independent J, J+, J−.
    J_th, enabled = np.asarray(gen.J_th), np.asarray(gen.enabled)
    active = enabled & ~stopped & ok
    over = Jt > J_th
    better = np.minimum(Jp, Jm) < Jt
    def near(x, y):  # different but within rounding: the decision may go either way
        return np.isfinite(x) & np.isfinite(y) & (x != y) & (np.abs(x - y) <= 1e-9)

    clear = ~near(Jt, J_th) & ~near(Jp, Jm) & ~near(np.minimum(Jp, Jm), Jt)
    want_dir = np.where(active & over & better, np.where(Jp <= Jm, 1, -1), 0)
    want_stop = np.where(~stopped & ~ok, G.STOP_UNREACHABLE,
                         np.where(active & over & ~better, G.STOP_DEAD_END, G.STOP_NONE))
    np.testing.assert_array_equal(out.direction[clear], want_dir[clear])
    np.testing.assert_array_equal(out.stop_reason[clear], want_stop[clear])
    np.testing.assert_array_equal(out.emitted, ~stopped & ok)
    np.testing.assert_array_equal(out.stopped, stopped | (out.stop_reason != 0))
    np.testing.assert_array_equal(new.stopped, out.stopped)
    np.testing.assert_allclose(new.q7, q7 + out.direction * np.asarray(gen.q7_dot) * DT, atol=1e-15)
    # Every branch of the rule occurs in this sample.
    assert clear.mean() > 0.95
    for cond in (want_dir == 1, want_dir == -1, active & ~over, want_stop == 1, want_stop == 2,
                 stopped, ~enabled & ok & over):
        assert (cond & clear).sum() >= 20, cond.sum()


def test_side_probes_can_be_skipped_where_not_needed():
    """The split stages compose to ``update``, and where ``needs_side_probes`` is False the
    decision does not depend on J± (what lets the batch kernel skip their two IK solutions)."""
    rng = np.random.default_rng(1)
    n = 2000
    r, a, b, q7, gen, stopped = _random_cases(rng, n)
    junk = rng.uniform(-1, 2, (2, n))  # arbitrary J± values
    with jax.enable_x64(True):
        state = G.GeneratorState(q7=jnp.asarray(q7), stopped=jnp.asarray(stopped))
        pose = G.Pose(r, a, b)

        @jax.jit
        def stages(state, pose, gen, jp, jm):
            here = jax.vmap(G.probe_here, in_axes=(0, 0, None, 0))(state, pose, ARM, gen)
            need = jax.vmap(G.needs_side_probes)(state, here, gen)
            Jp, Jm = jax.vmap(G.side_probes, in_axes=(0, 0, None, 0))(state, pose, ARM, gen)
            decide = jax.vmap(G.decide, in_axes=(0, 0, 0, 0, 0, None))
            return need, decide(state, here, Jp, Jm, gen, DT), decide(state, here, jp, jm, gen, DT)

        need, full, skipped = jax.tree.map(np.asarray, stages(state, pose, gen, *junk))
        ref = jax.tree.map(np.asarray, jax.jit(jax.vmap(G.update, in_axes=(0, 0, None, 0, None)))(
            state, pose, ARM, gen, DT))
    for got, want in zip(jax.tree.leaves(full), jax.tree.leaves(ref)):
        if got.dtype.kind == "f":  # another compiled program: rounding may differ by an ulp
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
        else:
            np.testing.assert_array_equal(got, want)
    # Both outcomes occur, and where J± are not needed any values give the same step.
    assert 100 < need.sum() < n - 100, need.sum()
    (new_f, out_f), (new_s, out_s) = full, skipped
    keep = ~need
    np.testing.assert_array_equal(new_s.q7[keep], new_f.q7[keep])
    np.testing.assert_array_equal(new_s.stopped[keep], new_f.stopped[keep])
    for f in ("direction", "stop_reason", "emitted", "stopped"):
        np.testing.assert_array_equal(getattr(out_s, f)[keep], getattr(out_f, f)[keep], err_msg=f)
    # ...and where they are needed, arbitrary values do change some decisions.
    assert (out_s.direction[need] != out_f.direction[need]).any()
