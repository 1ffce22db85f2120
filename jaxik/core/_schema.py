"""One declaration per parameter: ``param(default, range=..., unit=..., doc=..., kind=...)``.

Every setting (arm, generator, drives, metric thresholds, tool speed, a method's own
parameters) and every path-family parameter is declared once, on its dataclass field::

    J_th: float = param(0.9, range=closed(0.0, 1.0), doc="threshold of the indicators (fig. 7)")

and everything else is derived from these declarations: the sweep keys and their
validation messages (:mod:`jaxik.runs._sweep`), the ``__post_init__`` checks of the parameter
classes (:func:`check`), the runs-table columns in both directions (:mod:`jaxik.batch._table`),
the labels of reports and recordings (:func:`label`) and ``docs/settings.md``
(``python -m jaxik.schema`` writes it; a test fails when it is stale).

Why ``dataclasses.field(metadata=...)`` and not a descriptor or pydantic/msgspec: the
parameter classes are JAX pytrees (``jax.tree_util.register_dataclass``) whose leaves
are rebuilt from tracers and placeholder objects under ``jit``/``vmap``; a field's
metadata travels with the plain dataclass for free, costs nothing at trace time, and
JAX itself reads the same metadata (``static=True``). A descriptor would intercept
every attribute read inside traced code, and pydantic/msgspec models are not pytrees
and would coerce values (``segments = 2.7`` -> 2) where this schema must refuse them.

Kinds: ``float`` (a scalar or, with ``size=n``, a vector whose sweep keys are the
field's key (all elements) and ``item.format(i)`` for i = 1..n), ``int`` and ``bool``
(strict: a bool is no int, a float no int), ``choice`` (one of ``choices``),
``indicators`` (a set of the names ``INDICATOR_NAMES``, stored as a boolean mask; the
empty set is allowed everywhere: J = max over no indicator is −∞, so the relay hovers
(the one rule for the sweep and :class:`GeneratorParams`), ``text`` (a string), ``interval`` (a (low, high)
pair of numbers for path families), ``point`` (three numbers, e.g. a box centre; ``range``
bounds each) and ``method`` (a name of :mod:`jaxik.methods`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from jaxik.core._validate import check_range, check_real, check_shape_tail, is_placeholder, is_user_value

SCHEMA = "jaxik"
INDICATOR_NAMES = ("J1", "J2", "J3", "J4", "J5", "J6")


@dataclass(frozen=True)
class Range:
    """A range of valid values; ``None`` is an open infinite end."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    finite: bool = True  # False: an infinite value within the bounds is valid too (NaN never)

    def contains(self, x: float) -> bool:
        if math.isnan(x) or (self.finite and not math.isfinite(x)):
            return False
        if self.lo is not None and (x <= self.lo if self.lo_open else x < self.lo):
            return False
        return not (self.hi is not None and (x >= self.hi if self.hi_open else x > self.hi))

    def text(self) -> str:
        lo = "-inf" if self.lo is None else self.lo
        hi = "inf" if self.hi is None else self.hi
        return f"{'(' if self.lo_open else '['}{lo}, {hi}{')' if self.hi_open else ']'}"


def closed(lo: float | None, hi: float | None = None) -> Range:
    """``[lo, hi]`` (``hi=None``: no upper bound)."""
    return Range(lo, hi)


def above(lo: float) -> Range:
    """``(lo, inf]``: strictly above ``lo``."""
    return Range(lo, None, lo_open=True)


@dataclass(frozen=True)
class Spec:
    """The declaration of one parameter (see :func:`param`)."""

    key: str
    default: Any
    range: Range | None
    unit: str
    doc: str
    kind: str
    size: int | None = None
    item: str | None = None
    choices: tuple = ()

    def item_keys(self) -> list[str]:
        return [self.item.format(i + 1) for i in range(self.size)] if self.size and self.item else []

    def columns(self) -> list[str]:
        """The runs-table columns of this parameter."""
        if self.kind == "indicators":
            return [f"{n}_on" for n in INDICATOR_NAMES]
        return self.item_keys() or [self.key]

    def sweep_keys(self) -> list[str]:
        return [self.key, *self.item_keys()] if self.kind != "indicators" else [self.key]

    def default_value(self):
        if self.kind == "indicators":
            return tuple(INDICATOR_NAMES) if self.default == "all" else tuple(self.default)
        return self.default


KINDS = ("float", "int", "bool", "choice", "indicators", "interval", "point", "method", "text")


def param(default, *, range: Range | None = None, unit: str = "", doc: str, kind: str = "float",  # noqa: A002
          size: int | None = None, item: str | None = None, choices: tuple = (), static: bool = False):
    """A dataclass field carrying its :class:`Spec` (the field's name is the key)."""
    if kind not in KINDS:
        raise ValueError(f"param kind must be one of {KINDS}, got {kind!r}")
    spec = dict(default=default, range=range, unit=unit, doc=doc, kind=kind, size=size, item=item,
                choices=tuple(choices))
    meta = {SCHEMA: spec, "static": static}
    if kind == "indicators":
        mask = np.array([n in (INDICATOR_NAMES if default == "all" else default) for n in INDICATOR_NAMES])
        return dataclasses.field(default_factory=lambda: mask.copy(), metadata=meta)
    if size is not None:
        return dataclasses.field(default_factory=lambda: np.full(size, default, float), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def specs(cls) -> list[Spec]:
    """The declared parameters of one dataclass (fields without a declaration skipped)."""
    out = []
    for f in dataclasses.fields(cls):
        if SCHEMA in f.metadata:
            out.append(Spec(key=f.name, **f.metadata[SCHEMA]))
    return out


def nested(cls) -> list[tuple[str, type]]:
    """Fields of ``cls`` that are themselves declared dataclasses (e.g. ``Settings.arm``)."""
    return list(_nested(cls))


@functools.cache
def _nested(cls) -> tuple[tuple[str, type], ...]:
    out = []
    for f in dataclasses.fields(cls):
        if SCHEMA not in f.metadata and f.default_factory is not dataclasses.MISSING:
            value = f.default_factory()
            if dataclasses.is_dataclass(value):
                out.append((f.name, type(value)))
    return tuple(out)


def leaves(cls, prefix=()) -> list[tuple[tuple[str, ...], Spec]]:
    """Every declared parameter under ``cls``, with its attribute path."""
    out = [((*prefix, s.key), s) for s in specs(cls)]
    for name, sub in nested(cls):
        out += leaves(sub, (*prefix, name))
    return out


def label(spec: Spec) -> str:
    """The label of a parameter in reports and recordings: ``key (unit)``."""
    return f"{spec.key} ({spec.unit})" if spec.unit else spec.key


# ---------------------------------------------------------------- checks of built objects
def _user_leaves(obj):
    """The values of ``obj``'s fields and of its nested dataclasses' fields (static ones skipped)."""
    for f in dataclasses.fields(obj):
        if f.metadata.get("static"):
            continue
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            yield from _user_leaves(v)
        else:
            yield v


def check(obj, owner: str | None = None) -> None:
    """Check the concrete values of ``obj``'s declared fields (tracers pass through).

    A user's value must be of the declared kind: strings, ``None``, booleans, complex
    numbers and other objects are refused where a number is declared, never coerced
    (issue 10, item 9). When no field of ``obj`` (nested parameter classes included)
    holds a user's value, JAX is rebuilding the pytree from tracers, abstract values or
    sentinels (``None``, ``object()``) under a transform, and nothing is checked.
    Messages name ``Owner.field`` and the value (``ValueError``).
    """
    owner = owner or type(obj).__name__
    if not any(is_user_value(v) for v in _user_leaves(obj)):
        return
    for key, cls in _nested(type(obj)):  # Settings.arm must be an ArmParams, not another class
        value = getattr(obj, key)
        if not isinstance(value, cls):
            raise ValueError(f"{owner}.{key} must be a jaxik.{cls.__name__}, got {type(value).__name__}"
                             f"{'' if dataclasses.is_dataclass(value) else f' {value!r:.60}'}")
    for s in specs(type(obj)):
        if s.kind == "method":
            continue  # static; Settings resolves and checks it against the registry
        name, value = f"{owner}.{s.key}", getattr(obj, s.key)
        if is_placeholder(value):
            continue
        if s.kind == "float":
            arr = check_real(name, value)  # ValueError for None, str, bool, complex, objects
            if s.size is not None:
                check_shape_tail(name, arr, (s.size,))
            if s.range is not None:
                check_range(name, arr, lo=s.range.lo, hi=s.range.hi, lo_open=s.range.lo_open,
                            hi_open=s.range.hi_open)
            else:
                check_range(name, arr)
        elif s.kind == "indicators":
            arr = np.asarray(value) if isinstance(value, (np.ndarray, np.generic, list, tuple)) or hasattr(
                value, "__array__") else None
            if arr is None or arr.dtype != bool:
                what = f"dtype {arr.dtype}" if arr is not None else repr(value)
                raise ValueError(f"{name} must be a boolean mask over {list(INDICATOR_NAMES)}, got {what}")
            check_shape_tail(name, arr, (len(INDICATOR_NAMES),))
        elif s.kind in ("int", "bool", "interval", "point", "choice"):
            check_value(name, s, value)


def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def check_value(where: str, s: Spec, value):
    """Validate one user value of a declared parameter (strict types, no coercion).

    Returns the normalised value; raises ``ValueError`` naming ``where`` and the value.
    """
    if s.kind == "float":
        if not _is_number(value):
            raise ValueError(f"{where} = {value!r}: must be a number")
        value = float(value)
        if not (s.range or Range()).contains(value):
            raise ValueError(f"{where} = {value!r}: out of range, must lie in {(s.range or Range()).text()}")
        return value
    if s.kind == "int":
        if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)):
            raise ValueError(f"{where} = {value!r}: must be an integer")
        if s.range is not None and not s.range.contains(float(value)):
            raise ValueError(f"{where} = {value!r}: out of range, must lie in {s.range.text()}")
        return int(value)
    if s.kind == "bool":
        if not isinstance(value, (bool, np.bool_)):
            raise ValueError(f"{where} = {value!r}: must be true or false")
        return bool(value)
    if s.kind == "text":
        if not isinstance(value, str):
            raise ValueError(f"{where} = {value!r}: must be a string")
        return value
    if s.kind == "choice":
        if value not in s.choices:
            raise ValueError(f"{where} = {value!r}: must be one of {list(s.choices)}")
        return value
    if s.kind == "indicators":
        if not isinstance(value, (list, tuple)) or any(v not in INDICATOR_NAMES for v in value):
            raise ValueError(f"{where} = {value!r}: indicators must be a list of names from {list(INDICATOR_NAMES)}")
        return tuple(sorted(set(value)))
    if s.kind == "point":
        if not isinstance(value, (list, tuple)) or len(value) != 3 or not all(_is_number(v) for v in value):
            raise ValueError(f"{where} must be three numbers (x, y, z), got {value!r}")
        xyz = tuple(float(v) for v in value)
        if not all(math.isfinite(v) for v in xyz):
            raise ValueError(f"{where} must be three finite numbers, got {value!r}")
        if s.range is not None and not all(s.range.contains(v) for v in xyz):
            raise ValueError(f"{where} must lie in {s.range.text()} in each component, got {value!r}")
        return xyz
    if s.kind == "interval":
        if not isinstance(value, (list, tuple)) or len(value) != 2 or not all(_is_number(v) for v in value):
            raise ValueError(f"{where} must be a (low, high) pair of numbers, got {value!r}")
        a, b = float(value[0]), float(value[1])
        if not (math.isfinite(a) and math.isfinite(b)) or a > b:
            raise ValueError(f"{where} must be a finite (low, high) pair with low <= high, got {value!r}")
        if s.range is not None and not (s.range.contains(a) and s.range.contains(b)):
            raise ValueError(f"{where} must lie in {s.range.text()}, got {value!r}")
        return (a, b)
    return value
