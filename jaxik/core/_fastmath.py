"""Trigonometric functions used by the kinematics: fast in float32, exact otherwise.

Kept in one place so that the IK's accuracy/speed trade-off is decided here only.

Why: XLA's CPU ``atan2``/``acos``/``asin`` run at 0.04–0.09 G elements/s on this machine,
5–10× slower than NumPy's, and the batched step calls them 21 times per trajectory-step
(three IK solutions). For ``float32`` they are replaced by a minimax polynomial for
``atan`` on ``[0, 1]`` with octant reduction, built from ``+ * / sqrt select`` only, so
XLA fuses and vectorizes it with the rest of the step. For any other dtype (``float64``
under ``jax_enable_x64``, where results are compared to 1e-9) the exact ``jnp``
functions are used; the choice is made at trace time from the dtype.

``sin``/``cos``/``sincos`` and ``wrap`` (angles to (−π, π]) are here for the same reason:
XLA lowers ``sin``, ``cos`` and ``remainder`` on CPU to scalar library calls (7–10 ns an
element here, against ~1 ns for the polynomial), and a step evaluates ~50 of them. They
use a three-part Cody–Waite reduction by π/2 (exact for ``|x| < 12800``) and the Cephes
minimax polynomials on [−π/4, π/4].

Accuracy of the float32 versions (``tests/test_fastmath.py`` bounds them on dense grids):
``atan2`` within 2 ulp of the correctly rounded result (max abs error ~1.3e-7 rad near
±π), ``acos``/``asin`` within ~2.5e-7 rad on ``[-1, 1]``. Special values follow IEEE /
NumPy: ``atan2(±0, +0) = ±0``, ``atan2(±0, −0) = ±π``, ``atan2(±0, x<0) = ±π``,
``atan2(±inf, ±inf) = ±π/4, ±3π/4``, NaN in → NaN out, ``acos``/``asin`` of ``|x| > 1``
is NaN; ``sin``/``cos`` within 1.5e-7 absolute (≤ 2 ulp where the result is not tiny) for
``|x| ≤ 1e4``, NaN for ±inf/NaN; ``wrap`` within 2.5e-7 of the exact wrap for ``|x| ≤ 1e4``.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

# atan(a) ≈ a + a·s·P(s), s = a², a ∈ [0, 1]: a Lawson (iteratively reweighted) minimax
# fit of the absolute error, 7.4e-9 in exact arithmetic, ≤ 1.3 ulp evaluated in float32.
# One coefficient fewer gives 3.8 ulp, which is why the degree is 17.
_ATAN_COEFFS = (
    -0.3333298705924245,
    0.19990396621692363,
    -0.14185975267533826,
    0.10573931967369428,
    -0.0736670586642249,
    0.04112185733639381,
    -0.015132534724879985,
    0.0026222441787354697,
)

_HALF_PI = np.pi / 2


def _is_fast(dtype) -> bool:
    return jnp.dtype(dtype) == jnp.float32


def _atan_unit(a):
    """``atan(a)`` for ``a ∈ [0, 1]`` (float32)."""
    s = a * a
    p = jnp.asarray(_ATAN_COEFFS[-1], a.dtype)
    for c in _ATAN_COEFFS[-2::-1]:
        p = p * s + jnp.asarray(c, a.dtype)
    return a + a * s * p


def _atan2_f32(y, x):
    ax, ay = jnp.abs(x), jnp.abs(y)
    mx, mn = jnp.maximum(ax, ay), jnp.minimum(ax, ay)
    # 0/0 (both zero) → 0 so that the quadrant logic below yields ±0 / ±π as IEEE does;
    # inf/inf → 1 (π/4 octant). NaN passes through both tests and propagates.
    ratio = jnp.where(mx == 0, 0, jnp.where(mn == jnp.inf, 1, mn / mx)).astype(x.dtype)
    r = _atan_unit(ratio)
    r = jnp.where(ay > ax, jnp.asarray(_HALF_PI, x.dtype) - r, r)
    # signbit, not x < 0: atan2(±0, −0) = ±π.
    r = jnp.where(jnp.signbit(x), jnp.asarray(np.pi, x.dtype) - r, r)
    return jnp.copysign(r, y)


def atan2(y, x):
    """``atan2(y, x)``: fast polynomial in float32, ``jnp.arctan2`` otherwise."""
    y, x = jnp.asarray(y), jnp.asarray(x)
    dtype = jnp.result_type(y, x)
    if not _is_fast(dtype):
        return jnp.arctan2(y, x)
    return _atan2_f32(y.astype(dtype), x.astype(dtype))


def _cos_of_sin(x):
    # √((1−x)(1+x)) rather than √(1−x²): 1−x is exact near |x| = 1 (Sterbenz), so the
    # small complement, where acos/asin are steep, keeps its relative accuracy.
    return jnp.sqrt((1 - x) * (1 + x))


def arccos(x):
    """``arccos(x)`` as ``atan2(√((1−x)(1+x)), x)`` in float32, ``jnp.arccos`` otherwise."""
    x = jnp.asarray(x)
    if not _is_fast(x.dtype):
        return jnp.arccos(x)
    return _atan2_f32(_cos_of_sin(x), x)


def arcsin(x):
    """``arcsin(x)`` as ``atan2(x, √((1−x)(1+x)))`` in float32, ``jnp.arcsin`` otherwise."""
    x = jnp.asarray(x)
    if not _is_fast(x.dtype):
        return jnp.arcsin(x)
    return _atan2_f32(x, _cos_of_sin(x))


# ---------------------------------------------------------------- sin, cos, wrap
# π/2 = _PIO2_A + _PIO2_B + _PIO2_C: A has 8 significant bits, B 11, so j·A and j·B are
# exact in float32 for |j| < 2^13 (|x| < 12800) and the reduced argument keeps ~1e-15
# absolute accuracy; without this a float32 π/2 alone is off by 4.4e-8 per multiple.
_PIO2_A = 1.5703125
_PIO2_B = 0.0004837512969970703
_PIO2_C = 7.549790126404332e-08
_TWOPI_A = 6.28125
_TWOPI_B = 0.0019350051879882812
_TWOPI_C = 3.019916050561733e-07
# Cephes sinf/cosf minimax polynomials on [−π/4, π/4].
_SIN_COEFFS = (-1.6666654611e-1, 8.3321608736e-3, -1.9515295891e-4)
_COS_COEFFS = (4.166664568298827e-2, -1.388731625493765e-3, 2.443315711809948e-5)


def _horner(z, coeffs, dtype):
    p = jnp.asarray(coeffs[-1], dtype)
    for c in coeffs[-2::-1]:
        p = p * z + jnp.asarray(c, dtype)
    return p


def _sincos_f32(x):
    dt = x.dtype
    j = jnp.round(x * jnp.asarray(2 / np.pi, dt))
    r = ((x - j * jnp.asarray(_PIO2_A, dt)) - j * jnp.asarray(_PIO2_B, dt)) - j * jnp.asarray(_PIO2_C, dt)
    z = r * r
    s = r + r * z * _horner(z, _SIN_COEFFS, dt)
    c = 1 - jnp.asarray(0.5, dt) * z + z * z * _horner(z, _COS_COEFFS, dt)
    # Quadrant j mod 4: (sin, cos) = (s, c), (c, −s), (−s, −c), (−c, s).
    q = jnp.bitwise_and(j.astype(jnp.int32), 3)
    swap = jnp.bitwise_and(q, 1) == 1
    sin = jnp.where(swap, c, s)
    cos = jnp.where(swap, s, c)
    sin = jnp.where(q >= 2, -sin, sin)
    cos = jnp.where((q == 1) | (q == 2), -cos, cos)
    # ±inf: j is ±inf and r NaN already; keep NaN explicit for the int conversion.
    bad = ~jnp.isfinite(x)
    nan = jnp.asarray(np.nan, dt)
    return jnp.where(bad, nan, sin), jnp.where(bad, nan, cos)


def sincos(x):
    """``(sin x, cos x)``; one shared range reduction in float32, ``jnp`` otherwise."""
    x = jnp.asarray(x)
    if not _is_fast(x.dtype):
        return jnp.sin(x), jnp.cos(x)
    return _sincos_f32(x)


def sin(x):
    """``sin x``: polynomial in float32 (see :func:`sincos`), ``jnp.sin`` otherwise."""
    x = jnp.asarray(x)
    return _sincos_f32(x)[0] if _is_fast(x.dtype) else jnp.sin(x)


def cos(x):
    """``cos x``: polynomial in float32 (see :func:`sincos`), ``jnp.cos`` otherwise."""
    x = jnp.asarray(x)
    return _sincos_f32(x)[1] if _is_fast(x.dtype) else jnp.cos(x)


def wrap(x):
    """Angles to ``(−π, π]``: ``π − ((π − x) mod 2π)``.

    float32: the multiple of 2π is removed in three exact parts (``jnp.remainder`` by the
    float32 2π, off by 1.7e-7, would be both slower and less accurate).
    """
    x = jnp.asarray(x)
    if not _is_fast(x.dtype):
        return np.pi - jnp.remainder(np.pi - x, 2 * np.pi)
    dt = x.dtype
    pi, two_pi = jnp.asarray(np.pi, dt), jnp.asarray(2 * np.pi, dt)
    # x − 2π·round(x/2π) lands in [−π, π] up to rounding; fold the edges into (−π, π].
    n = jnp.round(x * jnp.asarray(1 / (2 * np.pi), dt))
    r = ((x - n * jnp.asarray(_TWOPI_A, dt)) - n * jnp.asarray(_TWOPI_B, dt)) - n * jnp.asarray(_TWOPI_C, dt)
    r = jnp.where(r <= -pi, r + two_pi, r)
    return jnp.where(r > pi, r - two_pi, r)


def hypot(x, y):
    """``√(x² + y²)``: plain in float32 (no overflow scaling: kinematic lengths are
    far from 1e19), ``jnp.hypot`` otherwise."""
    x, y = jnp.asarray(x), jnp.asarray(y)
    if not _is_fast(jnp.result_type(x, y)):
        return jnp.hypot(x, y)
    return jnp.sqrt(x * x + y * y)
