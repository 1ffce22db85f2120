"""Sweep files: TOML in, a validated :class:`Sweep` (families × settings) out.

A sweep file holds run-level keys, one or more path families, and the settings: fixed
values, grid axes (lists) and random axes (uniform / log-uniform ranges with a count),
either at the top level or in ``[[group]]`` tables whose settings are concatenated
(e.g. one fixed-base baseline plus a relay grid). Every axis of a group enters the
Cartesian product of that group; a random axis contributes ``count`` values drawn
with the sweep's seed.

    name = "default"                 # run-level keys (all optional)
    seed = 0
    trajectories = 1000              # per setting and family
    dt = 0.01
    duration = 30.0                  # s, the longest run; steps = round(duration / dt) + 1
    hold = 1.0                       # s: a run ends `hold` after its path's end (L/v),
                                     # at the latest at `duration`; inf: every run lasts `duration`
    dtype = "float32"
    chunk_size = 4096
    worst = 5                        # trajectories re-simulated into the recording

    [family]                         # or [[families]], one table each
    name = "seed_like"
    length = [4.0, 8.0]

    [[group]]
    label = "fixed base"
    method = "fixed"

    [[group]]
    label = "relay grid"
    method = "relay"
    [group.grid]
    J_th = [0.85, 0.9, 0.95]
    [group.random]
    dq7 = { dist = "loguniform", low = 0.002, high = 0.05, count = 3 }

    [[group]]
    label = "oracle"
    method = "oracle"
    trajectories = 256               # this group's settings run trajectories 0..255 only

Everything is checked before anything is compiled; errors name the file, the key and
the value (:class:`SweepError`, a ``ValueError``).
"""

from __future__ import annotations

import difflib
import glob
import hashlib
import itertools
import math
import os
import stat
import tomllib
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path as FsPath
from typing import Any

import numpy as np

from jaxik.runs._folder import check_name, input_copies
from jaxik.paths._families import FAMILIES, File, Orientation, family_from_name
from jaxik.core._params import DEFAULT_METHOD, Settings
from jaxik.core import _registry as _methods
from jaxik.core._run_keys import GROUP_SPECS, MAX_STEPS, RUN_SPECS, check_dt_in_dtype
from jaxik.core._text import check_label
from jaxik.core._schema import check_value, leaves, specs
from jaxik.batch._table import settings_from


class SweepError(ValueError):
    """A sweep file (or override) that cannot be run; the message names file, key and value."""


def setting_keys() -> dict[str, tuple]:
    """Every setting key -> ``(Spec, method or None)``: the shared settings' keys, then
    each registered method's own parameter keys (all derived from the declarations)."""
    keys: dict[str, tuple] = {}
    for _, spec in leaves(Settings):
        for k in spec.sweep_keys():
            keys[k] = (spec, None)
    for m in _methods.registered():
        for spec in specs(m.params) if m.params is not None else ():
            keys[spec.key] = (spec, m.name)
    return keys


DEFAULT_HOLD = RUN_SPECS["hold"].default
SECTION_KEYS = {"family", "families", "group", "grid", "random", "settings"}
GROUP_KEYS = {"label", "grid", "random", *GROUP_SPECS}
RANDOM_KEYS = {"dist", "low", "high", "count"}
# Settings are expanded into Python dicts and Settings (measured < 4 KB each, see
# jaxik.runs._size.SETTING_BYTES): 10**6 of them stay within a few GB.
MAX_SETTINGS = 10**6


@dataclass(frozen=True)
class Sweep:
    """A validated sweep: run-level values, families and the list of setting dicts."""

    name: str
    description: str
    seed: int
    trajectories: int
    dt: float
    steps: int
    dtype: str
    chunk_size: int
    worst: int
    families: tuple  # family objects (SeedLike, Spline, Paper)
    settings: tuple  # tuple of dicts: every setting key -> value, plus "label"
    source: str  # the TOML text
    path: str
    hold: float = DEFAULT_HOLD  # s after each path's end (inf: every run lasts `duration`)
    # Trajectories of each setting (its group's `trajectories`): setting i runs ids
    # 0..counts[i]-1 of every family; () = every setting runs all `trajectories`.
    counts: tuple = ()

    @property
    def duration(self) -> float:
        return (self.steps - 1) * self.dt

    def setting_counts(self) -> tuple[int, ...]:
        """The trajectories of each setting (ids ``0..n-1`` of every family)."""
        return self.counts or (self.trajectories,) * len(self.settings)

    @property
    def uniform(self) -> bool:
        """Every setting runs all ``trajectories`` (the plan of a sweep without group counts)."""
        return all(n == self.trajectories for n in self.setting_counts())

    def build_settings(self) -> list[Settings]:
        return [to_settings(s) for s in self.settings]

    def fingerprint(self) -> str:
        """A hash of everything that determines the results (for resume and multi-process checks)."""
        key = (self.seed, self.trajectories, self.dt, self.steps, self.dtype, self.chunk_size,
               self.hold, self.families, [sorted((k, repr(v)) for k, v in s.items()) for s in self.settings])
        # Per-setting counts only where some differ: a sweep without them keeps its fingerprint.
        text = repr(key if self.uniform else (*key, self.setting_counts()))
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _suggest(key: str, known) -> str:
    close = difflib.get_close_matches(key, list(known), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _unknown(file, section, key, known):
    raise SweepError(f"{file}: unknown key {section + key!r}{_suggest(key, known)}; known keys: {', '.join(sorted(known))}")


def _check_value(file: str, where: str, key: str, value: Any):
    spec, _ = setting_keys()[key]
    if spec.kind == "method":
        if value not in _methods.names():
            raise SweepError(f"{file}: {where} = {value!r}: method must be one of "
                             f"{', '.join(repr(n) for n in _methods.names())}")
        return value
    try:
        return check_value(where, spec, value)
    except ValueError as e:
        raise SweepError(f"{file}: {e}") from None


def _random_values(file, where, key, spec, rng):
    if not isinstance(spec, dict):
        raise SweepError(f"{file}: {where} = {spec!r}: a random axis is a table {{dist, low, high, count}}")
    for k in spec:
        if k not in RANDOM_KEYS:
            _unknown(file, where + ".", k, RANDOM_KEYS)
    dist = spec.get("dist", "uniform")
    if dist not in ("uniform", "loguniform"):
        raise SweepError(f"{file}: {where}.dist = {dist!r}: must be \"uniform\" or \"loguniform\"")
    for k in ("low", "high", "count"):
        if k not in spec:
            raise SweepError(f"{file}: {where}: missing key {k!r}")
    count = spec["count"]
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise SweepError(f"{file}: {where}.count = {count!r}: must be a positive integer")
    lo = _check_value(file, f"{where}.low", key, spec["low"])
    hi = _check_value(file, f"{where}.high", key, spec["high"])
    if lo > hi:
        raise SweepError(f"{file}: {where}: low = {lo!r} > high = {hi!r}")
    if dist == "loguniform":
        if lo <= 0:
            raise SweepError(f"{file}: {where}.low = {lo!r}: a log-uniform range needs low > 0")
        vals = np.exp(rng.uniform(np.log(lo), np.log(hi), count))
    else:
        vals = rng.uniform(lo, hi, count)
    return [float(v) for v in vals]


def _axes(file: str, prefix: str, table: dict, rng, group: bool = False) -> tuple[dict, list[tuple[str, list]]]:
    """Fixed values and the (key, values) axes of one group (``group``: a ``[[group]]``
    table, whose own run-level keys, :data:`GROUP_SPECS`, are read by :func:`_group_count`)."""
    fixed, axes = {}, []
    setting_keys_ = setting_keys()
    for key, value in table.items():
        if key in ("grid", "random", "label") or (group and key in GROUP_SPECS):
            continue
        if key not in setting_keys_:
            _unknown(file, prefix, key, set(setting_keys_) | GROUP_KEYS)
        fixed[key] = _check_value(file, prefix + key, key, value)
    grid = table.get("grid", {})
    if not isinstance(grid, dict):
        raise SweepError(f"{file}: {prefix}grid must be a table of lists")
    for key, values in grid.items():
        if key not in setting_keys_:
            _unknown(file, prefix + "grid.", key, setting_keys_)
        if not isinstance(values, list):
            raise SweepError(f"{file}: {prefix}grid.{key} = {values!r}: a grid axis must be a list")
        if not values:
            raise SweepError(f"{file}: {prefix}grid.{key} = []: empty grid axis")
        axes.append((key, [_check_value(file, f"{prefix}grid.{key}[{i}]", key, v) for i, v in enumerate(values)]))
    rand = table.get("random", {})
    if not isinstance(rand, dict):
        raise SweepError(f"{file}: {prefix}random must be a table")
    for key, spec in rand.items():
        if key not in setting_keys_ or setting_keys_[key][0].kind != "float":
            _unknown(file, prefix + "random.", key, [k for k, v in setting_keys_.items() if v[0].kind == "float"])
        axes.append((key, _random_values(file, f"{prefix}random.{key}", key, spec, rng)))
    return fixed, axes


def _group_count(file: str, where: str, table: dict, file_value: int, run_value: int) -> int:
    """A group's ``trajectories`` (:data:`GROUP_SPECS`): at most the file's run-level
    ``file_value``; cut to ``run_value``, the run-level value after a ``--trajectories``
    override, when that is smaller (a quick ``--trajectories 64`` try shrinks every group).
    Absent: ``run_value``."""
    if "trajectories" not in table:
        return run_value
    try:
        n = check_value(where, GROUP_SPECS["trajectories"], table["trajectories"])
    except ValueError as e:
        raise SweepError(f"{file}: {e}") from None
    if n > file_value:
        raise SweepError(f"{file}: {where} = {n!r}: more than the run-level trajectories = {file_value}; a group "
                         "runs a subset of the run's trajectories (ids 0..n-1), at most all of them")
    return min(n, run_value)


class PathLengthWarning(UserWarning):
    """A ``file`` family's path outlasts the sweep's duration: its rows are cut there."""


def _file_entries(file: str, where: str, value) -> list[str]:
    """A ``file`` family's ``path`` (a name, a glob or a list of them), each relative to
    the sweep file's folder made absolute; a run folder's own sweep.toml reads the copies
    the run made (:func:`jaxik.runs._folder.input_copies`)."""
    copies = input_copies(file) if file != "<sweep>" else None
    if copies is not None:
        return copies
    entries = [value] if isinstance(value, str) else value
    if not isinstance(entries, list) or not entries or not all(isinstance(p, str) and p for p in entries):
        raise SweepError(f"{file}: {where}.path = {value!r}: must be a file name, a glob or a non-empty list of them")
    base = FsPath(file).parent if file != "<sweep>" else FsPath.cwd()
    # The folder is escaped for glob: its own name may hold [ or *.
    return [p if os.path.isabs(p) else os.path.join(glob.escape(str(base)) if glob.has_magic(p) else str(base), p)
            for p in entries]


def _check_durations(file: str, where: str, fam: File, duration: float) -> None:
    """Warn (:class:`PathLengthWarning`) when a file's path, at the largest time scale,
    outlasts the sweep: each row runs at most ``duration``, like any family's."""
    for pf in fam.loaded:
        longest = pf.duration * fam.time_scale[1]
        if longest > duration:
            scaled = f" (× time_scale {fam.time_scale[1]:g}: {longest:.6g} s)" if fam.time_scale[1] != 1 else ""
            warnings.warn(f"{file}: {where}.path {pf.name}: lasts {pf.duration:.6g} s{scaled}, longer than the "
                          f"sweep's duration {duration:.6g} s: its rows stop there (progress < 1); raise duration to "
                          "run it whole", PathLengthWarning, stacklevel=4)


def _family(file: str, where: str, table: Any):
    if not isinstance(table, dict) or "name" not in table:
        raise SweepError(f"{file}: {where} must be a table with a 'name' (one of {list(FAMILIES)})")
    params = dict(table)
    name = params.pop("name")
    if not isinstance(name, str) or name not in FAMILIES:
        raise SweepError(f"{file}: {where}.name = {name!r}: unknown family{_suggest(str(name), FAMILIES)}; known: {', '.join(FAMILIES)}")
    known = {f.name for f in fields(FAMILIES[name])}
    for k in params:
        if k not in known:
            _unknown(file, where + ".", k, known)
    if "orientation" in params:
        ok = {f.name for f in fields(Orientation)}
        if not isinstance(params["orientation"], dict):
            raise SweepError(f"{file}: {where}.orientation must be a table")
        for k in params["orientation"]:
            if k not in ok:
                _unknown(file, where + ".orientation.", k, ok)
    if name == "file":
        if "path" not in params:
            raise SweepError(f"{file}: {where}: missing key 'path' (the path file(s), relative to the sweep file)")
        params["path"] = _file_entries(file, where, params["path"])
    try:
        return family_from_name(name, **params)
    except (TypeError, ValueError, OverflowError) as e:
        raise SweepError(f"{file}: {where}: {e}") from None


def _check_float32(file: str, items) -> None:
    """Refuse numbers that float32 cannot hold (families' parameters, setting values)."""
    big = float(np.finfo(np.float32).max)
    for item in items:
        pairs = item.items() if isinstance(item, dict) else (
            (f"{item.name}.{f.name}", getattr(item, f.name)) for f in fields(item))
        for key, v in pairs:
            flat = list(v.__dict__.values()) if hasattr(v, "__dataclass_fields__") else v if isinstance(v, tuple) else [v]
            for x in flat:
                for y in x if isinstance(x, tuple) else (x,):
                    if isinstance(y, (int, float)) and not isinstance(y, bool) and abs(y) > big:
                        raise SweepError(f"{file}: {key} = {v!r}: beyond float32 (|x| <= {big:.4g}); "
                                         "use dtype = \"float64\" or a smaller value")


def count_settings(doc: Mapping) -> int:
    """The number of settings a parsed sweep document expands to, without expanding it.

    Reads only the shapes (lengths of grid lists, ``count`` of random axes) of the
    top-level or ``[[group]]`` tables; values are validated later by the parser. Call it
    right after ``tomllib.loads`` and refuse before any axis is drawn or multiplied.
    """
    def group_count(g) -> int:
        if not isinstance(g, Mapping):
            return 1
        n = 1
        grid = g.get("grid", {})
        if isinstance(grid, Mapping):
            for v in grid.values():
                n *= len(v) if isinstance(v, list) else 1
        rand = g.get("random", {})
        if isinstance(rand, Mapping):
            for spec in rand.values():
                c = spec.get("count", 1) if isinstance(spec, Mapping) else 1
                n *= c if isinstance(c, int) and not isinstance(c, bool) and c > 0 else 1
        return n

    groups = doc.get("group")
    if isinstance(groups, list):
        return sum(group_count(g) for g in groups)
    return group_count(doc)


def parse_sweep(text: str, file: str = "<sweep>", overrides: dict | None = None,
                override_prefix: str = "overrides.") -> Sweep:
    """Validate a sweep's TOML text, plus ``overrides`` of its run-level keys (:class:`RunKeys`;
    a None value keeps the file's). Errors name the file, the key and the value; an
    override's key is written ``override_prefix + key`` (``run_sweep.py`` passes ``"--"``)."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SweepError(f"{file}: not valid TOML: {e}") from None
    setting_keys_ = setting_keys()
    for key in doc:
        if key not in RUN_SPECS and key not in SECTION_KEYS and key not in setting_keys_:
            _unknown(file, "", key, set(RUN_SPECS) | SECTION_KEYS | set(setting_keys_))
    # Refuse a grid too large to expand before a single axis is drawn or multiplied.
    n_settings = count_settings(doc)
    if n_settings > MAX_SETTINGS:
        raise SweepError(f"{file}: the grid and random axes expand to {n_settings:,} settings; at most {MAX_SETTINGS:,}")
    run = {}
    # An override's error names the override (a flag of run_sweep.py), not the file.
    given = [(f"{file}: ", k, k, doc[k]) for k in RUN_SPECS if k in doc] + [
        ("", f"{override_prefix}{k}", k, v) for k, v in (overrides or {}).items() if v is not None]
    for at, where, k, v in given:
        if k not in RUN_SPECS:
            _unknown("overrides", override_prefix, k, RUN_SPECS)
        try:
            run[k] = check_value(where, RUN_SPECS[k], v)
        except ValueError as e:
            raise SweepError(f"{at}{e}") from None
    if "steps" in run and "duration" in run:
        raise SweepError(f"{file}: give either steps or duration, not both")
    value = lambda k: run.get(k, RUN_SPECS[k].default)  # noqa: E731
    name = run["name"] if "name" in run else (FsPath(file).stem if file != "<sweep>" else "sweep")
    try:  # the name becomes a folder under runs/: one safe path component
        check_name(name, "name")
    except ValueError as e:
        raise SweepError(f"{file}: {e}") from None
    seed, trajectories, dt, hold, dtype = (value(k) for k in ("seed", "trajectories", "dt", "hold", "dtype"))
    chunk, worst = value("chunk_size"), value("worst")
    if "steps" in run:
        steps = run["steps"]
    else:
        ratio = value("duration") / dt
        if not ratio < MAX_STEPS:  # also catches inf: round() would overflow
            raise SweepError(f"{file}: duration = {value('duration')!r} / dt = {dt!r}: more than {MAX_STEPS:,} steps")
        steps = int(round(ratio)) + 1
        if steps < 2:
            raise SweepError(f"{file}: duration = {value('duration')!r} / dt = {dt!r}: {steps} step, T must be >= 2")
    try:  # dt as the kernel computes with it, in the sweep's dtype
        check_dt_in_dtype("dt", dt, dtype, steps)
    except ValueError as e:
        raise SweepError(f"{file}: {e}") from None

    if "family" in doc and "families" in doc:
        raise SweepError(f"{file}: give either [family] or [[families]], not both")
    if "families" in doc:
        if not isinstance(doc["families"], list) or not doc["families"]:
            raise SweepError(f"{file}: families must be a non-empty array of tables")
        fams = tuple(_family(file, f"families[{i}]", t) for i, t in enumerate(doc["families"]))
    else:
        fams = (_family(file, "family", doc.get("family", {"name": "seed_like"})),)
    names = [f.name for f in fams]
    if len(set(names)) != len(names):
        raise SweepError(f"{file}: families: each family may appear once, got {names}")
    for i, fam in enumerate(fams):
        if isinstance(fam, File):
            _check_durations(file, f"families[{i}]" if "families" in doc else "family", fam, (steps - 1) * dt)

    if dtype == "float32":  # a value that is finite here must not become inf in the kernel
        _check_float32(file, fams)
    rng = np.random.default_rng(seed)
    base_table = doc.get("settings", {})
    if not isinstance(base_table, dict):
        raise SweepError(f"{file}: settings = {base_table!r}: must be a table")
    for k in base_table:
        if k not in setting_keys_:
            _unknown(file, "settings.", k, setting_keys_)
    base, _ = _axes(file, "settings.", base_table, rng)
    top = {k: doc[k] for k in doc if k in setting_keys_ or k in ("grid", "random")}
    groups = doc.get("group")
    if groups is None:
        groups = [top]
    elif top:
        raise SweepError(f"{file}: with [[group]] tables, put grid/random/setting keys inside the groups (found {sorted(top)} at the top level)")
    if not isinstance(groups, list) or not groups:
        raise SweepError(f"{file}: group must be a non-empty array of tables")
    settings, counts = [], []
    file_trajectories = doc.get("trajectories", RUN_SPECS["trajectories"].default)  # checked above when given
    for gi, g in enumerate(groups):
        prefix = f"group[{gi}]." if "group" in doc else ""
        if not isinstance(g, dict):
            raise SweepError(f"{file}: {prefix or 'group'} must be a table")
        fixed, axes = _axes(file, prefix, g, rng, group="group" in doc)
        n_group = (_group_count(file, f"{prefix}trajectories", g, file_trajectories, trajectories)
                   if "group" in doc else trajectories)
        label = g.get("label", f"group {gi}") if "group" in doc else ""
        try:  # printed in the CLI's tables and the reports: no control characters
            check_label(f"{prefix}label", label)
        except ValueError as e:
            raise SweepError(f"{file}: {e}") from None
        keys = [k for k, _ in axes]
        if len(set(keys)) != len(keys):
            raise SweepError(f"{file}: {prefix}: axis given twice among {keys}")
        both = sorted(set(keys) & set(fixed))
        if both:
            raise SweepError(f"{file}: {prefix}{both[0]} is given both as a fixed value and as an axis")
        for combo in itertools.product(*[v for _, v in axes]):
            s = {**base, **fixed, **dict(zip(keys, combo)), "label": label}
            method = s.get("method", DEFAULT_METHOD)
            for k in s:
                owner = setting_keys_.get(k, (None, None))[1]
                if owner is not None and owner != method:
                    raise SweepError(f"{file}: {prefix}{k} = {s[k]!r}: a parameter of method {owner!r}, "
                                     f"but this setting's method is {method!r}")
            settings.append(s)
            counts.append(n_group)
    if dtype == "float32":
        _check_float32(file, settings)
    return Sweep(name=name, description=value("description"), seed=seed, trajectories=trajectories,
                 dt=dt, steps=steps, dtype=dtype, chunk_size=chunk, worst=worst, families=fams,
                 settings=tuple(settings), source=text, path=file, hold=hold,
                 counts=() if all(n == trajectories for n in counts) else tuple(counts))


def _file_kind(mode: int) -> str:
    kinds = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a named pipe (FIFO)"), (stat.S_ISCHR, "a character device"),
             (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))
    return next((what for test, what in kinds if test(mode)), "not a regular file")


def load_sweep(path, overrides: dict | None = None, override_prefix: str = "overrides.") -> Sweep:
    """Read and validate a sweep file (:func:`parse_sweep`)."""
    p = FsPath(path)
    try:
        mode = os.stat(p).st_mode
    except FileNotFoundError:
        raise SweepError(f"{path}: no such sweep file") from None
    except OSError as e:  # a name too long, a loop of links, a folder that may not be read...
        raise SweepError(f"{path}: cannot be read as a sweep file ({e.strerror or e})") from None
    if not stat.S_ISREG(mode):  # a FIFO or a device would block or never end; a folder is no file
        raise SweepError(f"{path}: is {_file_kind(mode)}, not a sweep file (a TOML text file)")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise SweepError(f"{path}: not UTF-8 text (byte {e.object[e.start]:#04x} at offset {e.start})") from None
    return parse_sweep(text, str(p), overrides, override_prefix)


def to_settings(s: dict) -> Settings:
    """The :class:`Settings` of one setting dict (keys of :func:`setting_keys`; absent
    keys keep the declared defaults)."""
    return settings_from(s)
