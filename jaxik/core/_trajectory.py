"""A sampled program path of the tool: times, points and orientations."""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from jaxik.core._validate import check_finite, check_nondecreasing, check_real, is_user_value

UNIT_TOL = 1e-5


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Trajectory:
    """Desired tool poses ``r*(t)``, ``a*(t)``, ``b*(t)`` in ``Oxyz``, sampled at a uniform ``dt``.

    Attributes:
        t: sample times, shape ``(*batch, T)``, uniformly spaced, T >= 2.
        r: tool working point, ``(*batch, T, 3)``.
        a, b: unit approach and binormal vectors, ``a·b = 0``, ``(*batch, T, 3)``.
        s: arc length along the path at each sample, ``(*batch, T)``; if omitted it is the
           cumulative length of the polyline through ``r`` (paths built by jaxik carry
           their exact arc length). Used for the fraction of the path completed.
    """

    t: Float[Array, "*batch T"]
    r: Float[Array, "*batch T 3"]
    a: Float[Array, "*batch T 3"]
    b: Float[Array, "*batch T 3"]
    s: Float[Array, "*batch T"] | None = None

    def __post_init__(self):
        fields = {"t": self.t, "r": self.r, "a": self.a, "b": self.b}
        if not any(is_user_value(x) for x in fields.values()):
            return  # tracers, abstract values or sentinels: JAX is rebuilding the pytree
        # A user's value: strings, None, booleans and complex numbers are refused, not coerced.
        t, r, a, b = (check_real(f"Trajectory.{k}", x) for k, x in fields.items())
        if any(x is None for x in (t, r, a, b)):
            return  # mixed with placeholders (JAX rebuilding under a transform)
        for name, x in (("t", t), ("r", r), ("a", a), ("b", b)):
            check_finite(f"Trajectory.{name}", x)
        if t.ndim < 1 or t.shape[-1] < 2:
            raise ValueError(f"Trajectory.t must hold at least 2 samples, got shape {t.shape}")
        for name, x in (("r", r), ("a", a), ("b", b)):
            if x.shape != t.shape + (3,):
                raise ValueError(f"Trajectory.{name} must have shape {t.shape + (3,)}, got {x.shape}")
        dt = np.diff(t, axis=-1)
        if np.any(dt <= 0):
            raise ValueError(f"Trajectory.t must increase strictly (in {t.dtype}), got a step dt = "
                             f"{dt[dt <= 0].ravel()[0].item()!r}")
        if t.dtype.kind == "f" and np.any(dt < np.finfo(t.dtype).tiny):
            # A subnormal step: its digits are lost, and every speed |dq|/dt overflows.
            raise ValueError(f"Trajectory.t: a step dt = {dt[dt < np.finfo(t.dtype).tiny].ravel()[0].item()!r} is "
                             f"below the smallest normal {t.dtype} number {float(np.finfo(t.dtype).tiny):.4g}")
        d0 = dt[..., :1]
        if np.any(np.abs(dt - d0) > 1e-6 * np.maximum(np.abs(t).max(), 1.0) + 1e-9):
            raise ValueError("Trajectory.t must be uniformly spaced (one dt for the whole path)")
        for name, x in (("a", a), ("b", b)):
            n = np.linalg.norm(x, axis=-1)
            bad = np.abs(n - 1) > UNIT_TOL
            if np.any(bad):
                raise ValueError(f"Trajectory.{name} must be unit vectors, got |{name}| = {n[bad].ravel()[0]!r}")
        dot = np.abs(np.sum(a * b, axis=-1))
        if np.any(dot > UNIT_TOL):
            raise ValueError(f"Trajectory.a and .b must be orthogonal, got a·b = {dot[dot > UNIT_TOL].ravel()[0]!r}")
        if self.s is not None:
            s = check_real("Trajectory.s", self.s)
            if s is not None:
                check_finite("Trajectory.s", s)
                if s.shape != t.shape:
                    raise ValueError(f"Trajectory.s must have shape {t.shape}, got {s.shape}")
                # s is an arc length: it never runs backwards along the path.
                check_nondecreasing("Trajectory.s", s)

    @property
    def dt(self):
        """The sampling step (per batch row when batched)."""
        return self.t[..., 1] - self.t[..., 0]

    @property
    def arc_length(self):
        """``s`` if given, else the cumulative polyline length through ``r``."""
        if self.s is not None:
            return self.s
        seg = jnp.linalg.norm(jnp.diff(jnp.asarray(self.r), axis=-2), axis=-1)
        zero = jnp.zeros(seg.shape[:-1] + (1,), seg.dtype)
        return jnp.concatenate([zero, jnp.cumsum(seg, axis=-1)], axis=-1)

    def __getitem__(self, idx) -> "Trajectory":
        """Select batch rows: ``traj[i]`` is the i-th trajectory of a batch."""
        pick = lambda x: None if x is None else x[idx]  # noqa: E731
        return Trajectory(t=pick(self.t), r=pick(self.r), a=pick(self.a), b=pick(self.b), s=pick(self.s))

    def __iter__(self):
        """The trajectories of a batch, in order (``for tr in jaxik.sample_paths(...)``).
        Without it Python iterated ``traj[0], traj[1], ...`` for ever: a JAX array clamps an
        index past its end instead of raising IndexError."""
        if jnp.ndim(self.t) < 2:
            raise TypeError("a single Trajectory is not iterable; the rows of a batch are traj[i]")
        return (self[i] for i in range(jnp.shape(self.t)[0]))
