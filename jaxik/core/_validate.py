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


# ---------------------------------------------------------------- strict types at the library boundary
UINT32_END = 2**32


def is_placeholder(x: Any) -> bool:
    """Whether ``x`` is something JAX puts into a pytree while it transforms one (a tracer,
    an abstract value such as ``ShapeDtypeStruct``) rather than a user's value."""
    if isinstance(x, jax.core.Tracer):
        return True
    return not isinstance(x, (np.ndarray, np.generic, jax.Array)) and hasattr(x, "shape") and hasattr(x, "dtype")


def check_real(name: str, x: Any, *, allow_none: bool = False) -> np.ndarray | None:
    """``x`` as a real (integer or floating) NumPy array, or ``None`` for a JAX placeholder.

    Strings, bytes, ``None`` (unless ``allow_none``), booleans, complex numbers and
    anything else that is not a real number or array of them raise ``ValueError``
    naming ``name``: they are refused, never coerced.
    """
    if x is None:
        if allow_none:
            return None
        raise ValueError(f"{name} must be a real number or array, got None")
    if is_placeholder(x):
        return None
    if isinstance(x, (str, bytes)):
        raise ValueError(f"{name} must be a real number or array, got the string {x!r}")
    if isinstance(x, (bool, np.bool_)):
        raise ValueError(f"{name} must be a real number or array, got the boolean {x!r}")
    if isinstance(x, (complex, np.complexfloating)):
        raise ValueError(f"{name} must be a real number or array, got the complex number {x!r}")
    if not isinstance(x, (int, float, np.ndarray, np.generic, jax.Array, list, tuple)):
        raise ValueError(f"{name} must be a real number or array, got {type(x).__name__} {x!r:.60}")
    try:
        arr = np.asarray(x)
    except (ValueError, TypeError, OverflowError) as e:  # ragged lists and the like
        raise ValueError(f"{name} must be a real number or array, got {x!r:.60} ({e})") from None
    if arr.dtype.kind not in "iuf":
        what = {"b": "booleans", "c": "complex numbers", "U": "strings", "S": "bytes", "O": "objects"}.get(
            arr.dtype.kind, f"dtype {arr.dtype}")
        raise ValueError(f"{name} must hold real numbers, got {what}: {_show(arr)}")
    return arr


def check_nondecreasing(name: str, x: Any) -> None:
    """Raise ``ValueError`` if ``x`` decreases anywhere along its last axis."""
    arr = concrete(x)
    if arr is None or arr.ndim == 0:
        return
    d = np.diff(arr, axis=-1)
    if np.any(d < 0):
        i = np.argwhere(d < 0)[0]
        at = tuple(int(v) for v in i)
        raise ValueError(f"{name} must be non-decreasing, got {arr[at].item()!r} then "
                         f"{arr[at[:-1] + (at[-1] + 1,)].item()!r} at index {at[-1]}")


def check_uint32(name: str, x: Any) -> np.ndarray:
    """``x`` as an int64 array of integers in [0, 2**32) (a seed, trajectory ids), else ``ValueError``.

    Booleans, floats (even integral ones), strings and values outside the range are refused:
    ids must never wrap modulo 2**32 into another trajectory.
    """
    if isinstance(x, (bool, np.bool_)) or x is None or isinstance(x, (str, bytes, float, complex)):
        raise ValueError(f"{name} must be an integer in [0, 2**32), got {x!r}")
    if isinstance(x, (list, tuple)) and any(isinstance(v, bool) for v in x):
        raise ValueError(f"{name} must hold integers in [0, 2**32), got a boolean in {list(x)[:6]!r}")
    if isinstance(x, int):  # a Python int of any size: compare before NumPy can overflow
        if not 0 <= x < UINT32_END:
            raise ValueError(f"{name} must lie in [0, 2**32), got {x!r}")
        return np.asarray(x, np.int64)
    try:
        arr = np.asarray(x)
    except (ValueError, TypeError, OverflowError) as e:
        raise ValueError(f"{name} must hold integers in [0, 2**32), got {x!r:.60} ({e})") from None
    if arr.dtype.kind == "O" and all(isinstance(v, int) and not isinstance(v, bool) for v in arr.ravel()):
        bad = [v for v in arr.ravel() if not 0 <= v < UINT32_END]
        raise ValueError(f"{name} must lie in [0, 2**32), got {bad[0]!r}" if bad else
                         f"{name} must hold integers in [0, 2**32), got {x!r:.60}")
    if arr.dtype.kind not in "iu":
        raise ValueError(f"{name} must hold integers in [0, 2**32), got dtype {arr.dtype}: {_show(arr)}")
    bad = (arr < 0) | (arr.astype(np.uint64) >= UINT32_END) if arr.dtype.kind == "i" else arr >= UINT32_END
    if np.any(bad):
        raise ValueError(f"{name} must lie in [0, 2**32), got {_show(arr[bad])}")
    return arr.astype(np.int64)


def is_user_value(x: Any) -> bool:
    """Whether ``x`` is a value a user wrote (a number, string, array, list), as opposed to
    ``None``, a tracer, an abstract value or a sentinel that JAX puts into a pytree."""
    if is_placeholder(x):
        return False
    return isinstance(x, (str, bytes, bool, int, float, complex, np.ndarray, np.generic, jax.Array, list, tuple))


def resolve_dtype(dtype) -> str:
    """``"float32"`` or ``"float64"`` for a dtype argument (None: JAX's default float), else ``ValueError``."""
    if dtype is None:
        return jax.numpy.zeros(()).dtype.name
    try:
        name = jax.numpy.dtype(dtype).name
    except TypeError:
        raise ValueError(f"dtype must be float32 or float64, got {dtype!r}") from None
    if name not in ("float32", "float64"):
        raise ValueError(f"dtype must be float32 or float64, got {dtype!r}")
    return name
