"""Parameter pytrees: the arm, the q7 generator, the drives and the metric thresholds.

Each is a frozen dataclass registered as a pytree, so a batch of settings is the same
class with a leading batch axis on every leaf. Concrete values are validated where they
are built (the public boundary); tracers pass through untouched.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import jax
import numpy as np
from jaxtyping import Array, Bool, Float

from ._validate import check_range, check_shape_tail, concrete

HALF_PI = float(np.pi / 2)


def _default(value, n: int):
    return field(default_factory=lambda: np.full(n, value))


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class ArmParams:
    """The PUMA-type arm on the vehicle (docs/method.md, "Parameters used in the seed").

    Attributes:
        L1: vertical column from the base ``O'`` to the shoulder, m.
        L2: upper arm, m.  L3: forearm (shoulder of joint 3 to the wrist point W), m.
        L4: W to the tool working point, m.
        q_max: symmetric joint limits ``|q_i| < q_i,max`` for i = 1..6, rad, shape ``(6,)``.
        q7_max: the vehicle's travel limit ``|q7| < q7,max`` along x, m.
    """

    L1: Float[Array, "*batch"] | float = 0.4
    L2: Float[Array, "*batch"] | float = 0.7
    L3: Float[Array, "*batch"] | float = 0.7
    L4: Float[Array, "*batch"] | float = 0.1
    q_max: Float[Array, "*batch 6"] = _default(HALF_PI, 6)
    q7_max: Float[Array, "*batch"] | float = 3.0

    def __post_init__(self):
        check_range("ArmParams.L1", self.L1, lo=0.0)
        check_range("ArmParams.L2", self.L2, lo=0.0, lo_open=True)
        check_range("ArmParams.L3", self.L3, lo=0.0, lo_open=True)
        check_range("ArmParams.L4", self.L4, lo=0.0)
        check_shape_tail("ArmParams.q_max", self.q_max, (6,))
        check_range("ArmParams.q_max", self.q_max, lo=0.0, lo_open=True)
        check_range("ArmParams.q7_max", self.q7_max, lo=0.0, lo_open=True)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class GeneratorParams:
    """The relay generator of q7 (docs/method.md, "The q7 generator", the seed's fig. 7).

    Attributes:
        J_th: threshold ``J_th`` in [0, 1] above which the vehicle moves.
        q7_dot: base speed ``q̇7*`` while moving, m/s (>= 0).
        dq7: probe step ``Δq7`` > 0 for ``J±``, m.
        enabled: ``False`` is the fixed base (``q7 ≡ q7_0``), the seed's section 2 baseline.
        indicators: which of the six indicators J1..J6 enter ``J = max``, shape ``(6,)``.
    """

    J_th: Float[Array, "*batch"] | float = 0.9
    q7_dot: Float[Array, "*batch"] | float = 0.3
    dq7: Float[Array, "*batch"] | float = 0.01
    enabled: Bool[Array, "*batch"] | bool = True
    indicators: Bool[Array, "*batch 6"] = field(default_factory=lambda: np.ones(6, bool))

    def __post_init__(self):
        check_range("GeneratorParams.J_th", self.J_th, lo=0.0, hi=1.0)
        check_range("GeneratorParams.q7_dot", self.q7_dot, lo=0.0)
        check_range("GeneratorParams.dq7", self.dq7, lo=0.0, lo_open=True)
        check_shape_tail("GeneratorParams.indicators", self.indicators, (6,))
        ind = concrete(self.indicators)
        if ind is not None and ind.dtype != bool:
            raise ValueError(f"GeneratorParams.indicators must be booleans, got dtype {ind.dtype}")


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class DriveParams:
    """Real drives that follow the program at a limited speed (contour-error model).

    Attributes:
        omega_max: joint speed limits, rad/s, shape ``(6,)``.
        v7_max: the vehicle's speed limit along x, m/s.
    """

    omega_max: Float[Array, "*batch 6"] = _default(1.5, 6)
    v7_max: Float[Array, "*batch"] | float = 0.5

    def __post_init__(self):
        check_shape_tail("DriveParams.omega_max", self.omega_max, (6,))
        check_range("DriveParams.omega_max", self.omega_max, lo=0.0, lo_open=True)
        check_range("DriveParams.v7_max", self.v7_max, lo=0.0, lo_open=True)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class MetricParams:
    """Thresholds that define the events counted by the metrics.

    Attributes:
        jump_speed: a step with ``|Δq_i|/dt`` above it is a jump (the seed's
            "unpredictable reversal"); 10 rad/s is beyond any drive, so only
            discontinuities of the program count.
        reversal_band: a dead band on ``|Δq_i|/dt``, rad/s; steps slower than it do not
            change the remembered direction of motion (so rounding noise is no reversal).
        max_reversal_rate: the "smooth" level's bound on every joint's velocity
            reversals per second of the run's own path time, 1/s.
        contour_tol: the "drivable" level's bound on the contour error under the
            rate-limited drives, m.
    """

    jump_speed: Float[Array, "*batch"] | float = 10.0
    reversal_band: Float[Array, "*batch"] | float = 0.01
    max_reversal_rate: Float[Array, "*batch"] | float = 2.0
    contour_tol: Float[Array, "*batch"] | float = 0.005

    def __post_init__(self):
        check_range("MetricParams.jump_speed", self.jump_speed, lo=0.0, lo_open=True)
        check_range("MetricParams.reversal_band", self.reversal_band, lo=0.0)
        check_range("MetricParams.max_reversal_rate", self.max_reversal_rate, lo=0.0)
        check_range("MetricParams.contour_tol", self.contour_tol, lo=0.0)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Settings:
    """One full setting of a run: everything that may vary per row of a sweep.

    ``tool_speed`` (m/s along the path) is used by the batch engine, which evaluates
    the path itself; a sampled :class:`Trajectory` already carries its timing.
    """

    arm: ArmParams = field(default_factory=ArmParams)
    gen: GeneratorParams = field(default_factory=GeneratorParams)
    drive: DriveParams = field(default_factory=DriveParams)
    metric: MetricParams = field(default_factory=MetricParams)
    tool_speed: Float[Array, "*batch"] | float = 0.3

    def __post_init__(self):
        check_range("Settings.tool_speed", self.tool_speed, lo=0.0, lo_open=True)


def cast_floats(tree, dtype):
    """Cast every floating leaf of ``tree`` to ``dtype``: the pose decides the precision."""

    def cast(x):
        x = jax.numpy.asarray(x)
        return x.astype(dtype) if jax.numpy.issubdtype(x.dtype, jax.numpy.floating) else x

    return jax.tree.map(cast, tree)


def replace(obj, **changes):
    """``dataclasses.replace`` re-exported for the frozen parameter classes."""
    return dataclasses.replace(obj, **changes)
