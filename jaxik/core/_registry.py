"""The method registry: named resolvers of the base coordinate q7 (``jaxik.methods``).

A :class:`Method` is one registry entry. The contract:

- ``name``: the value of the sweep key / runs-table column ``method``.
- ``params``: ``None`` or its own parameter dataclass, declared with
  :func:`jaxik.schema.param` (and registered as a pytree). Its fields become sweep keys
  and runs-table columns under their plain names (``k = [0.5, 1.0]`` in a sweep group of
  that method; a column ``k``, NaN on rows of other methods). A key may not collide with
  a shared setting key or another method's key (:func:`register` refuses it). The built
  instance is ``Settings.params``.
- exactly one of
  - a per-sample **step**: ``init(dtype, q7_0) -> state`` and
    ``update(state, pose: Pose, settings: Settings, dt) -> (state, GeneratorOutput)``,
    a pure function of one pose and one setting (the batch engine vmaps and scans it;
    ``jaxik.simulate`` scans it). ``state`` is any pytree whose ``q7`` and
    ``stopped`` fields are what the step means by them; e.g. ``gradient``: params
    ``k``, ``tau``, ``activation``, state ``(q7, stopped, phi, dphi)``;
  - a **whole-path solver**: ``solve(paths: Path, settings: Settings, steps, dt, shared, **static)
    -> (Metrics, extras)`` over a batch of paths (leading axis B) and their settings
    (``shared``: the family's table, None or the ``file`` family's, which it passes to
    ``jaxik.paths.pose_at``);
    e.g. ``oracle``: a DP over a q7 grid along each path. ``prepare(table, dt) -> dict``
    (optional) gives ``static``: hashable keyword arguments computed from the concrete
    settings table of the group before tracing (the oracle's grid size). A solver may
    also give a **replay step** ``update`` (without ``init``) that follows the plan the
    solver recovers for one trajectory, and ``replay_init(traj, settings) -> state``
    that solves that trajectory and returns the step's initial state holding its plan:
    :func:`jaxik.simulate` then scores the plan through the shared step and metrics.
- ``metrics``: the names of the extra metric columns the method adds; a step gives
  them with ``finish(state) -> {name: value}`` (per sample), a solver returns them as
  ``extras`` (batched). Rows of other methods hold NaN (None for text columns) there.
  ``columns(extras) -> extras`` (optional, host side, NumPy) turns them into the table's
  values (e.g. the oracle's blocking codes into names); ``text`` names the extra columns
  that hold text. In the runs table every extra column has one type in every chunk
  (whichever methods a chunk holds, so part files concatenate): text columns are
  strings (missing: null), the others floats of the run's dtype (a bool is 1.0 / 0.0).

- ``grid`` (optional, a solver's): ``grid(table, dt) -> int``, the cells its grid holds
  per step of one row of the (stacked) settings ``table`` of its group; the run's size
  estimate counts them (:func:`jaxik.runs._size.check_plan`: the oracle's grid grows as
  ``q7_max / (q7_dot·dt/refine)``). ``grid_numbers``: the numbers (of the run's dtype) it
  holds per cell of one row's grid in flight, which the memory estimate counts (the
  oracle's buffer: two value tables and its probes of AHEAD steps, 80 a cell).
- ``levels``: the success levels of :data:`LEVELS` the method assesses (default all). A
  level it does not assess is "not assessed", never a zero: its rate and interval are NaN
  in :func:`jaxik.stats.summarize` and print as "–" in the CLI table, the report and the
  recording (the oracle: ``("completed", "clean")``; its smooth and drivable columns hold
  False only because a bool column has no NaN).
- ``stages`` (optional, a step's): its update split into :class:`Stages`, so that the
  batch kernel may skip work no row of a tile needs (the relay's J± probes).
- ``lookahead`` (optional, a step's): ``lookahead(settings, dt) -> steps``, how far ahead
  of the current step the step reads the program path (an int per row, traced). With it
  the step is ``update(state, pose, settings, dt, ahead)``, ``ahead`` a
  :class:`jaxik.core._program.Ahead` whose ``pose(i)`` is the program pose ``i`` steps
  ahead, clipped to ``lookahead`` steps by the engine (:func:`jaxik.engine._step.step`):
  causal by construction (the preview generator). A look-ahead step has no ``stages``.
- ``shared_pose`` (a step's, default False): the engine hands the step and the metrics
  one computed copy of the step's program pose (:func:`jaxik.engine._step.step`), where
  XLA CPU otherwise evaluates the path again, scalar ``sin``/``cos`` calls included, in
  each kernel that reads the pose (the gradient resolver: 25 against 9 calls per row and
  step; a relay step shares its pose already, as the operand of its J± ``cond``).
- ``batch_as`` (optional, a step's): ``(name, as_settings, dtypes, unset)``: in the float
  dtypes ``dtypes`` the batch engine computes this method's rows in the kernel of the
  registered step ``name``, each with its setting mapped by ``as_settings(settings) ->
  Settings`` of that method (single or stacked), so a sweep with both compiles one kernel
  for the two; ``jaxik.simulate`` runs its replays the same way, on the other method's
  program, with the :class:`jaxik.core._program.GeneratorOutput` fields ``unset`` (the
  ones this method never computes) NaN in the histories. Only in the dtypes where those
  rows and histories are this method's own step's to the last bit, as a test must keep
  checking: the fixed base is the relay with its generator off (``gen.enabled = False``)
  in float32, its J± unset; in float64 a few rows differ in the last bit, and it keeps
  its own step there (tests/test_batch.py).
- ``legacy_fusion`` (a step's): the dtypes in which its programs compile with XLA CPU's
  legacy fusion emitters on CPU (:func:`jaxik.core._compile.kernel_compiler_options`;
  they compile a step about twice as fast). Default float32 only, where every step's rows
  were checked; a step lists float64 once its float64 rows under them were checked
  against the default emitters' (tests/test_compile.py, for every method that lists it):
  the relay, the fixed base and the preview do; the gradient does not (its float64 rows
  under them are unchecked: its slope is right there since it is written by hand,
  tests/test_gradient.py, but the jax.jvp tangent it replaced was wrong there).

The method is static per group: ``Settings.method`` is pytree metadata, so the batch
engine compiles one kernel per method (a ``batch_as`` method's rows go through the other
method's) and runs each chunk's rows of a method through that kernel only. This module
knows no method: each lives in its own module of :mod:`jaxik.methods`, whose
``__init__`` registers the shipped ones in one place, and the engine is handed the
:class:`Method` object (it never looks a name up). Adding a method = one module defining
a :class:`Method` + one :func:`register` call; the sweep parser, the runs table,
``docs/settings.md`` and the reports read the registry.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

from jaxik.core._schema import specs


# The success levels, weakest first; each is the previous one and more
# (jaxik.engine._metrics.finalize computes them; docs/method.md, "Success levels").
LEVELS = ("completed", "clean", "smooth", "drivable")
# The float dtypes a run computes in (a step's ``legacy_fusion`` may list both).
FLOAT_DTYPES = ("float32", "float64")


class Stages(NamedTuple):
    """A method's update split where a batch may skip work (the relay's J± probes).

    ``update(state, pose, settings, dt)`` equals ``decide(state, here, *side(state, pose,
    settings), settings, dt)``, and where ``needs(state, here, settings)`` is False the
    result of ``decide`` does not depend on what ``side`` returned (only the output's
    J± fields, which no metric reads). The batch engine therefore evaluates ``side``
    only when some row of its tile needs it (benchmarks/README.md, "skip_probes")."""

    here: Callable[..., Any]
    needs: Callable[..., Any]
    side: Callable[..., Any]
    decide: Callable[..., Any]


@dataclass(frozen=True)
class Method:
    """A named resolver of q7 (see the module docstring for the contract)."""

    name: str
    doc: str
    params: type | None = None
    init: Callable[[Any, Any], Any] | None = None
    update: Callable[..., tuple[Any, Any]] | None = None  # -> (state, jaxik.GeneratorOutput)
    solve: Callable[..., tuple[Any, dict]] | None = None
    metrics: tuple[str, ...] = ()
    finish: Callable[[Any], dict] | None = None
    prepare: Callable[[Any, float], dict] | None = None
    replay_init: Callable[[Any, Any], Any] | None = None
    columns: Callable[[dict], dict] | None = None
    text: tuple[str, ...] = ()
    stages: Stages | None = None
    grid: Callable[[Any, float], int] | None = None
    levels: tuple[str, ...] = LEVELS
    lookahead: Callable[[Any, Any], Any] | None = None
    legacy_fusion: tuple[str, ...] = ("float32",)
    shared_pose: bool = False
    batch_as: tuple[str, Callable[[Any], Any], tuple[str, ...], tuple[str, ...]] | None = None
    # A generic solver's numbers per cell: its value and the 6 joints, old and new, plus temporaries.
    grid_numbers: int = 16

    def __post_init__(self):
        if not self.levels or any(lv not in LEVELS for lv in self.levels):
            raise ValueError(f"method {self.name!r}: levels {self.levels!r} must be some of {LEVELS}")
        step = self.init is not None and self.update is not None
        if step == (self.solve is not None):
            raise ValueError(f"method {self.name!r}: give either init and update (a per-sample step) "
                             "or solve (a whole-path solver, optionally with a replay update), "
                             "not both or neither")
        if self.lookahead is not None and (self.solve is not None or self.stages is not None):
            raise ValueError(f"method {self.name!r}: a look-ahead is a per-sample step's, without stages")
        if not set(self.legacy_fusion) <= set(FLOAT_DTYPES):
            raise ValueError(f"method {self.name!r}: legacy_fusion {self.legacy_fusion!r} must be some of {FLOAT_DTYPES}")
        if self.batch_as is not None and (not step or len(self.batch_as) != 4
                                          or not set(self.batch_as[2]) <= set(FLOAT_DTYPES)):
            raise ValueError(f"method {self.name!r}: batch_as is a per-sample step's (name, as_settings, dtypes, "
                             f"unset), in some of {FLOAT_DTYPES}")
        if self.solve is not None and (self.update is None) != (self.replay_init is None):
            raise ValueError(f"method {self.name!r}: a solver's replay step needs both update and replay_init")

    @property
    def is_step(self) -> bool:
        return self.solve is None


_REGISTRY: dict[str, Method] = {}
# The keys of the shared settings (jaxik.core._params declares them here once Settings is
# defined): a method's parameter may not take one.
_RESERVED: set[str] = set()


def reserve(keys) -> None:
    """Declare setting keys that no method's parameter may take (the shared settings')."""
    _RESERVED.update(keys)


def register(method: Method) -> Method:
    """Add ``method`` to the registry (its parameter keys must be new)."""
    if method.name in _REGISTRY:
        raise ValueError(f"method {method.name!r} is already registered")
    taken = set(_RESERVED)
    for m in _REGISTRY.values():
        taken |= {s.key for s in (specs(m.params) if m.params else ())} | set(m.metrics)
    for s in specs(method.params) if method.params else ():
        if s.key in taken:
            raise ValueError(f"method {method.name!r}: parameter key {s.key!r} is already a setting key")
    _REGISTRY[method.name] = method
    return method


def unregister(name: str) -> None:
    """Remove a method (tests that register a temporary one)."""
    _REGISTRY.pop(name, None)


def get(name: str) -> Method:
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; known: {', '.join(_REGISTRY)}") from None


def names() -> tuple[str, ...]:
    return tuple(_REGISTRY)


def registered() -> tuple[Method, ...]:
    return tuple(_REGISTRY.values())
