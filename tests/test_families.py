"""Paths start clean (docs/method.md, "Path families"): 10 000 draws of every family, each
first pose reachable with the base at q7 = 0 and inside every joint limit of the seed's arm.

The start poses are checked with the NumPy reference IK (jaxik/testing.py, the table of
formula (2) implemented literally, float64), not with the JAX IK the families use to redraw.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxik
from jaxik.paths._families import START_MARGIN
from jaxik.paths._geometry import evaluate
from jaxik.testing import ik as ref_ik

N = 10_000


def _start_poses(family, n, block=2048):
    """The first poses of paths 0..n-1 of ``family`` (seed 0), drawn on the batch kernel's
    own draw program (``jaxik.sample_family``; a path depends only on its key, and the
    program's compile is shared with every other test that draws the family), ``block``
    paths at a time: the workspace family's 32 candidate starts × 257 curve points per path
    would need ~1 GB at once."""
    first = jax.jit(jax.vmap(lambda p: evaluate(p, jnp.zeros((), jnp.float32))))
    block = min(block, n)
    ids = np.arange(-(-n // block) * block)  # whole blocks: one shape, one compile
    poses = [first(jaxik.sample_family(family, 0, ids[i:i + block], "float32")) for i in range(0, len(ids), block)]
    return jax.tree.map(lambda *x: np.concatenate(x)[:n], *poses)


# The README's layer checks the first 2 000 starts of each generated family; the heavier
# layer that CI runs after it (-m e2e) checks all N (issue 18 item 5: 0 unclean starts in
# 10 000 draws), ~10 s more CPU, most of it the workspace family's 32 candidate starts per
# path. The seed's own family is one path.
GENERATED = [jaxik.SeedLike(), jaxik.Spline(), jaxik.Workspace()]
CASES = ([pytest.param(f, 2_000, id=f"{f.name}-2000") for f in GENERATED]
         + [pytest.param(f, N, id=f"{f.name}-{N}", marks=pytest.mark.e2e) for f in GENERATED]
         + [pytest.param(jaxik.Paper(), 1, id="paper")])


@pytest.mark.parametrize("family,n", CASES)
def test_every_start_is_reachable_and_within_limits(family, n):
    pose = jax.tree.map(lambda x: np.asarray(x, np.float64), _start_poses(family, n))
    L = np.ones(n)
    q, ok = ref_ik(tuple(pose.r.T), tuple(pose.a.T), tuple(pose.b.T), np.zeros(n), 0.4 * L, 0.7 * L, 0.7 * L, 0.1 * L)
    q = np.stack(q, 1)
    assert (~ok).sum() == 0
    assert (np.abs(q) >= np.pi / 2).any(1).sum() == 0  # inside every limit
    if family.name != "paper":  # the seed's own path starts where the seed put it
        # ... with the margin the families draw with (less 1e-3 rad: float32 draws, float64 check).
        margin = START_MARGIN - 1e-3
        assert (np.abs(q) > np.pi / 2 - margin).any(1).sum() == 0
        assert (q[:, 2] > -margin).sum() == 0 and (np.abs(q[:, 4]) < margin).sum() == 0
        # The draws still spread over the start box (the redraw is not one fixed point).
        assert np.ptp(pose.r[:, 0]) > 0.5 and np.ptp(pose.r[:, 2]) > 0.3
