"""Parameter pytrees: the arm, the q7 generator, the drives and the metric thresholds.

Each is a frozen dataclass registered as a pytree, so a batch of settings is the same
class with a leading batch axis on every leaf. Concrete values are validated where they
are built (the public boundary); tracers pass through untouched.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import jax
import numpy as np
from jaxtyping import Array, Bool, Float

from jaxik.core import _registry
from jaxik.core._schema import above, check, closed, leaves, param
from jaxik.core._validate import concrete

HALF_PI = float(np.pi / 2)
DEFAULT_METHOD = "relay"  # the method of a setting that names none


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class ArmParams:
    """The PUMA-type arm on the vehicle (docs/method.md, "Parameters used in the seed")."""

    L1: Float[Array, "*batch"] | float = param(0.4, range=closed(0.0), unit="m",
                                               doc="vertical column from the base O' to the shoulder")
    L2: Float[Array, "*batch"] | float = param(0.7, range=above(0.0), unit="m", doc="upper arm")
    L3: Float[Array, "*batch"] | float = param(0.7, range=above(0.0), unit="m",
                                               doc="forearm (shoulder of joint 3 to the wrist point W)")
    L4: Float[Array, "*batch"] | float = param(0.1, range=closed(0.0), unit="m", doc="W to the tool working point")
    q_max: Float[Array, "*batch 6"] = param(HALF_PI, range=above(0.0), unit="rad", size=6, item="q{}_max",
                                            doc="symmetric joint limits |q_i| < q_i,max, i = 1..6")
    q7_max: Float[Array, "*batch"] | float = param(3.0, range=above(0.0), unit="m",
                                                   doc="the vehicle's travel limit |q7| < q7,max along x")

    def __post_init__(self):
        check(self)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class GeneratorParams:
    """The q7 generator's parameters (docs/method.md, "The q7 generator", the seed's fig. 7).

    ``enabled`` is the low-level switch of :func:`jaxik.methods._relay.update` (a traced
    boolean, kept for per-sample callers); sweeps, the batch engine and the runs table
    choose the fixed base statically with ``Settings.method = "fixed"``.
    """

    J_th: Float[Array, "*batch"] | float = param(0.9, range=closed(0.0, 1.0),
                                                 doc="threshold J_th above which the vehicle moves")
    q7_dot: Float[Array, "*batch"] | float = param(0.3, range=closed(0.0), unit="m/s",
                                                   doc="base speed q7_dot* while moving")
    dq7: Float[Array, "*batch"] | float = param(0.01, range=above(0.0), unit="m", doc="probe step dq7 of J+ and J-")
    enabled: Bool[Array, "*batch"] | bool = True
    indicators: Bool[Array, "*batch 6"] = param("all", kind="indicators",
                                                doc="the indicators J1..J6 that enter J = max (empty: J = -inf)")

    def __post_init__(self):
        check(self)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class DriveParams:
    """Real drives that follow the program at a limited speed (contour-error model)."""

    omega_max: Float[Array, "*batch 6"] = param(1.5, range=above(0.0), unit="rad/s", size=6, item="omega{}_max",
                                                doc="joint speed limits of the drives")
    v7_max: Float[Array, "*batch"] | float = param(0.5, range=above(0.0), unit="m/s",
                                                   doc="the vehicle's speed limit along x")

    def __post_init__(self):
        check(self)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class MetricParams:
    """Thresholds that define the events counted by the metrics."""

    jump_speed: Float[Array, "*batch"] | float = param(
        10.0, range=above(0.0), unit="rad/s",
        doc="a step with |dq_i|/dt above it is a jump (beyond any drive: only discontinuities count)")
    reversal_band: Float[Array, "*batch"] | float = param(
        0.01, range=closed(0.0), unit="rad/s",
        doc="dead band on |dq_i|/dt: slower steps keep the remembered direction")
    max_reversal_rate: Float[Array, "*batch"] | float = param(
        2.0, range=closed(0.0), unit="1/s",
        doc="the smooth level's bound on every joint's velocity reversals per second of path time")
    contour_tol: Float[Array, "*batch"] | float = param(
        0.005, range=closed(0.0), unit="m",
        doc="the drivable level's bound on the contour error under the rate-limited drives")

    def __post_init__(self):
        check(self)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Settings:
    """One full setting of a run: everything that may vary per row of a sweep.

    ``method`` (static: one compiled kernel per method, the fixed base's float32 rows in the
    relay's, :mod:`jaxik.methods`) names the
    resolver of q7; ``params`` holds that method's own parameter dataclass (``None``
    for ``fixed`` and ``relay``, which read ``gen``). ``method=None`` resolves to
    ``"fixed"`` when ``gen.enabled`` is concretely all False, else ``"relay"`` (the
    pre-registry spelling of the fixed base). ``tool_speed`` (m/s along the path) is
    used by the batch engine, which evaluates the path itself; a sampled
    :class:`Trajectory` already carries its timing.
    """

    arm: ArmParams = field(default_factory=ArmParams)
    gen: GeneratorParams = field(default_factory=GeneratorParams)
    drive: DriveParams = field(default_factory=DriveParams)
    metric: MetricParams = field(default_factory=MetricParams)
    tool_speed: Float[Array, "*batch"] | float = param(0.3, range=above(0.0), unit="m/s",
                                                       doc="tool speed along the path")
    method: str | None = param(None, kind="method", static=True, doc="the resolver of q7 (jaxik.methods)")
    params: Any = None

    def __post_init__(self):
        check(self)
        if self.method is None:
            en = concrete(self.gen.enabled)
            object.__setattr__(self, "method", "fixed" if en is not None and not en.any() else DEFAULT_METHOD)
        m = _registry.get(self.method)  # ValueError naming an unknown method
        if m.params is None:
            if self.params is not None:
                raise ValueError(f"Settings.params: method {self.method!r} has no parameters, got {self.params!r}")
        elif self.params is None:
            object.__setattr__(self, "params", m.params())  # the method's declared defaults
        elif not isinstance(self.params, m.params):
            raise ValueError(f"Settings.params must be a {m.params.__name__} for method {self.method!r}, "
                             f"got {type(self.params).__name__}")


# No method's parameter may take a shared setting's key (jaxik.core._registry.register).
_registry.reserve(k for _, s in leaves(Settings) for k in s.sweep_keys() + s.columns())


def cast_floats(tree, dtype):
    """Cast every floating leaf of ``tree`` to ``dtype``: the pose decides the precision."""

    def cast(x):
        x = jax.numpy.asarray(x)
        return x.astype(dtype) if jax.numpy.issubdtype(x.dtype, jax.numpy.floating) else x

    return jax.tree.map(cast, tree)


def replace(obj, **changes):
    """``dataclasses.replace`` re-exported for the frozen parameter classes."""
    return dataclasses.replace(obj, **changes)
