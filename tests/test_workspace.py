"""The ``workspace`` family: every point reachable from the fixed base, and still not trivial."""

from __future__ import annotations

import jax
import numpy as np
import pytest

import jaxik
from jaxik.paths._families import FAMILIES, Workspace, family_from_name

N_PATHS, STEPS, DT = 256, 200, 0.03  # 6 s at 0.3 m/s: past the end of most paths


@jax.jit
def _ik_all(traj):
    arm = jaxik.ArmParams()
    one = lambda r, a, b: jaxik.ik(r, a, b, 0.0, arm)  # noqa: E731
    return jax.vmap(jax.vmap(one))(traj.r, traj.a, traj.b)


@pytest.fixture(scope="module")
def draws():
    traj = jaxik.sample_paths("workspace", 5, np.arange(N_PATHS), STEPS, DT)
    q, ok = _ik_all(traj)
    return traj, np.asarray(q), np.asarray(ok)


def test_every_point_reachable_at_q7_zero(draws):
    traj, q, ok = draws
    assert FAMILIES["workspace"] is Workspace and family_from_name("workspace") == Workspace()
    assert int((~ok).sum()) == 0  # of 256 x 200 = 51200 poses
    # The paths are not trivial: most cross x = 0 (the third singular position's plane at
    # q7 = 0, where q4, q5, q6 flip), many leave |q3| < π/2, half turn the tool.
    x = np.asarray(traj.r)[..., 0]
    crosses = np.any(x > 0, -1) & np.any(x < 0, -1)
    q3_out = np.any(np.abs(q[..., 2]) >= np.pi / 2, -1)
    turned = np.any(np.abs(np.asarray(traj.a)[..., 1] - 1) > 1e-3, -1)
    assert crosses.mean() > 0.4 and 0.3 < q3_out.mean() < 0.9 and 0.3 < turned.mean() < 0.7

    # The shrinking keeps every wrist point within reach - L4·angle_max of the shoulder.
    w = np.asarray(traj.r) - 0.1 * np.asarray(traj.a) - np.array([0.0, 0.0, 0.4])
    assert np.linalg.norm(w, axis=-1).max() <= 1.4


def test_fixed_base_is_not_hopeless(draws):
    # The fixed base's program is the IK at q7 = 0: count the paths with no joint at its
    # limit and no jump (|Δq|/dt > 10 rad/s), the metrics' definitions of a clean run.
    _, q, _ = draws
    viol = np.any(np.abs(q) >= np.pi / 2, axis=(-1, -2))
    jump = np.any(np.abs(np.diff(q, axis=1)) / DT > 10.0, axis=(-1, -2))
    clean = ~viol & ~jump
    assert 0.05 < clean.mean() < 0.4  # measured: 28 of 256 (11 %)


@pytest.mark.parametrize("kw,match", [({"center": (0.0, 2.0, 0.4)}, "no room"),
                                      ({"spread": (1, -1, 0)}, "spread"), ({"waypoints": 1}, "waypoints")])
def test_workspace_validated(kw, match):
    with pytest.raises(ValueError, match=match):
        Workspace(**kw)
