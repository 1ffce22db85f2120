"""Boundary validation: concrete user values are checked, tracers pass through.

Pytrees are rebuilt by JAX from tracers (under ``jit``/``vmap``) and sometimes from
placeholder objects, so every check here is skipped unless the value is concrete.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np


def concrete(x: Any) -> np.ndarray | None:
    """``x`` as a NumPy array if it is a concrete number or array, else ``None``."""
    if isinstance(x, jax.core.Tracer):
        return None
    if isinstance(x, (bool, int, float, np.ndarray, np.generic, jax.Array, list, tuple)):
        try:
            arr = np.asarray(x)
        except Exception:  # noqa: BLE001 - anything not convertible is not ours to check
            return None
        if arr.dtype.kind in "biuf":
            return arr
    return None


def _show(arr: np.ndarray) -> str:
    flat = arr.ravel()
    if flat.size == 1:
        return repr(flat[0].item())
    bad = flat[:6].tolist()
    return f"{bad}{' ...' if flat.size > 6 else ''}"


def check_finite(name: str, x: Any) -> None:
    arr = concrete(x)
    if arr is not None and not np.all(np.isfinite(arr)):
        idx = np.flatnonzero(~np.isfinite(arr.ravel()))[0]
        raise ValueError(f"{name} must be finite, got {arr.ravel()[idx]!r} (at flat index {idx})")


def check_range(
    name: str,
    x: Any,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
) -> None:
    """Raise ``ValueError`` naming ``name`` and the offending value if ``x`` leaves the range."""
    arr = concrete(x)
    if arr is None:
        return
    check_finite(name, arr)
    bad = np.zeros(arr.shape, bool)
    if lo is not None:
        bad |= (arr <= lo) if lo_open else (arr < lo)
    if hi is not None:
        bad |= (arr >= hi) if hi_open else (arr > hi)
    if np.any(bad):
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        rng = f"{lb}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}{rb}"
        raise ValueError(f"{name} must lie in {rng}, got {_show(arr[bad])}")


def check_shape_tail(name: str, x: Any, tail: tuple[int, ...]) -> None:
    arr = concrete(x)
    if arr is None:
        return
    if arr.shape[arr.ndim - len(tail):] != tail or arr.ndim < len(tail):
        raise ValueError(f"{name} must have trailing shape {tail}, got shape {arr.shape}")
