"""Property tests of the sweep parser against hostile input (hypothesis).

Random TOML documents, built from the sweep's own keys with values of every type
(right and wrong, huge, non-finite, nested), random text and random bytes are written
into sweep files. Each must either parse into a sweep whose settings can be built, or
raise :class:`jaxik.SweepError` with a one-line message naming the file: never another
exception, never a traceback. Sizes are kept such that a document the parser wrongly
expands cannot exhaust memory before the refusal this checks for.
"""

from __future__ import annotations

import math
import os
import re
import tempfile
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import jaxik
from jaxik import SweepError
from jaxik.runs import _orchestrate as R
from jaxik.runs._folder import FolderError
from jaxik.runs._sweep import RUN_SPECS, count_settings, setting_keys

# JAXIK_FUZZ_EXAMPLES=5000 searches deeper (by hand); the suite's default stays small.
# derandomize: the suite runs the same examples every time (no flaky CI); a deeper
# search by hand finds new ones.
FUZZ = settings(max_examples=int(os.environ.get("JAXIK_FUZZ_EXAMPLES", 150)), deadline=None,
                derandomize="JAXIK_FUZZ_EXAMPLES" not in os.environ, suppress_health_check=[HealthCheck.too_slow])


# ---------------------------------------------------------------- a small TOML writer
_BARE = re.compile(r"[A-Za-z0-9_-]+")
_ESC = {'"': '\\"', "\\": "\\\\", "\n": "\\n", "\t": "\\t", "\r": "\\r", "\b": "\\b", "\f": "\\f"}


class Raw(str):
    """A TOML literal written as is (dates and times)."""


def _str(s: str) -> str:
    return '"' + "".join(_ESC.get(c, c if c.isprintable() or c == " " else f"\\u{ord(c):04x}" if ord(c) < 0x10000
                                  else f"\\U{ord(c):08x}") for c in s) + '"'


def _key(k: str) -> str:
    return k if _BARE.fullmatch(k) else _str(k)


def dumps_value(v) -> str:
    if isinstance(v, Raw):
        return str(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        r = repr(v)
        return r if any(c in r for c in ".en") else r + ".0"
    if isinstance(v, str):
        return _str(v)
    if isinstance(v, list):
        return "[" + ", ".join(dumps_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {dumps_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def dumps(doc: dict) -> str:
    """Top-level keys as ``key = value`` lines (tables inline): valid TOML for any document."""
    return "".join(f"{_key(k)} = {dumps_value(v)}\n" for k, v in doc.items())


# ---------------------------------------------------------------- values and documents
text = st.text(st.characters(exclude_categories=("Cs",)), max_size=12)
finite = st.floats(allow_nan=False, allow_infinity=False)
numbers = st.one_of(
    st.integers(-3, 5), st.integers(), st.sampled_from([2**31, 2**32, 2**63 - 1, -(2**63), 10**12, 10**400 // 10**300]),
    st.floats(-2.0, 2.0), finite, st.sampled_from([0.0, -0.0, 1e-320, 1e308, 3.5e38, math.inf, -math.inf, math.nan]),
)
dates = st.sampled_from([Raw("1979-05-27T07:32:00Z"), Raw("1979-05-27"), Raw("07:32:00"), Raw("1979-05-27T07:32:00")])
scalars = st.one_of(numbers, st.booleans(), text, dates,
                    st.sampled_from(["fixed", "relay", "seed_like", "spline", "paper", "float32", "float64", "J1",
                                     "uniform", "loguniform", "1.0", "nan", ""]))
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                       st.dictionaries(text, inner, max_size=3)), max_leaves=6)

# The keys every method shares (a method's own keys need that method), by kind.
SETTING_KEYS = {k: (spec.kind,) for k, (spec, owner) in setting_keys().items() if owner is None}
SETTING_NAMES = sorted(SETTING_KEYS)
FLOAT_SETTINGS = [k for k in SETTING_NAMES if SETTING_KEYS[k][0] == "float"]
hostile = st.one_of(values, st.sampled_from([10**9, 10**12, 2**64, -(2**63), 1e39, -1e39, math.inf, math.nan, -1, 0,
                                             True, "1.0", [], {}, [[1.0]], Raw("1979-05-27")]))


def good_setting(key: str):
    """A value the parser should accept for setting ``key``."""
    kind = SETTING_KEYS[key][0]
    if kind == "method":
        return st.sampled_from(["fixed", "relay"])
    if kind == "indicators":
        return st.lists(st.sampled_from(["J1", "J2", "J3", "J4", "J5", "J6"]), min_size=1, max_size=3)
    return st.floats(0.01, 1.0)


@st.composite
def good_group(draw, with_label: bool):
    g = {}
    for k in draw(st.lists(st.sampled_from(SETTING_NAMES), max_size=3, unique=True)):
        g[k] = draw(good_setting(k))
    free = [k for k in SETTING_NAMES if k not in g]
    axes = draw(st.lists(st.sampled_from(free), max_size=3, unique=True))
    grid = [k for k in axes if draw(st.booleans()) or SETTING_KEYS[k][0] != "float"]
    if grid:
        g["grid"] = {k: draw(st.lists(good_setting(k), min_size=1, max_size=3)) for k in grid}
    rand = [k for k in axes if k not in grid]
    if rand:
        g["random"] = {}
        for k in rand:
            lo, hi = sorted(draw(st.tuples(st.floats(0.01, 1.0), st.floats(0.01, 1.0))))
            g["random"][k] = {"dist": draw(st.sampled_from(["uniform", "loguniform"])), "low": lo, "high": hi,
                              "count": draw(st.integers(1, 3))}
    if with_label and draw(st.booleans()):
        g["label"] = draw(text)
    return g


def _pair(lo, hi):
    return st.tuples(st.floats(lo, hi), st.floats(lo, hi)).map(lambda p: sorted(p))


@st.composite
def good_family(draw):
    name = draw(st.sampled_from(["seed_like", "spline", "paper"]))
    f = {"name": name}
    if name == "seed_like":
        opts = {"segments": st.integers(1, 9), "length": _pair(0.5, 6.0), "y0": _pair(0.9, 1.3),
                "x0": _pair(-0.6, 0.2), "z0": _pair(0.1, 0.6), "heading": _pair(-0.4, 0.4), "loop": st.floats(0, 1)}
    elif name == "spline":
        opts = {"waypoints": st.integers(2, 6), "start_x": _pair(-0.5, 0.3), "x": _pair(-0.6, 2.6),
                "y": _pair(0.9, 1.3), "z": _pair(0.1, 0.8)}
    else:
        opts = {}
    for k in draw(st.lists(st.sampled_from(sorted(opts)), max_size=3, unique=True)) if opts else ():
        f[k] = draw(opts[k])
    if name != "paper" and draw(st.booleans()):
        f["orientation"] = {"probability": draw(st.floats(0, 1)), "angle": draw(_pair(0.1, 1.0)),
                            "start": draw(_pair(0.0, 0.7)), "span": draw(_pair(0.05, 0.3))}
    return f


@st.composite
def good_documents(draw):
    """A sweep the parser should accept."""
    doc = {}
    opts = {"name": st.sampled_from(["fuzz", "relay grid"]), "description": text, "seed": st.integers(0, 2**32 - 1),
            "trajectories": st.integers(1, 8), "dtype": st.sampled_from(["float32", "float64"]),
            "chunk_size": st.integers(1, 64), "worst": st.integers(0, 5), "dt": st.floats(0.005, 0.1)}
    for k in draw(st.lists(st.sampled_from(sorted(opts)), max_size=4, unique=True)):
        doc[k] = draw(opts[k])
    which = draw(st.integers(0, 2))
    if which == 1:
        doc["steps"] = draw(st.integers(2, 50))
    elif which == 2:
        doc["duration"] = draw(st.floats(0.05, 1.0))
    fams = draw(st.lists(good_family(), min_size=0, max_size=3, unique_by=lambda f: f["name"]))
    if len(fams) == 1 and draw(st.booleans()):
        doc["family"] = fams[0]
    elif fams:
        doc["families"] = fams
    if draw(st.booleans()):
        doc["settings"] = {k: draw(good_setting(k)) for k in draw(st.lists(st.sampled_from(SETTING_NAMES), max_size=2, unique=True))}
    if draw(st.booleans()):
        doc["group"] = draw(st.lists(good_group(True), min_size=1, max_size=3))
    else:
        doc.update(draw(good_group(False)))
    return doc


def _paths(v, at=()):
    """Every (path, value) inside a document, tables and arrays included."""
    yield at, v
    if isinstance(v, dict):
        for k, x in v.items():
            yield from _paths(x, at + (k,))
    elif isinstance(v, list):
        for i, x in enumerate(v):
            yield from _paths(x, at + (i,))


def _set(doc, path, value):
    node = doc
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value


@st.composite
def documents(draw):
    """A good sweep with 0 to 3 hostile edits: a value replaced by a hostile one, an
    unknown or duplicated key added, or a key removed. Most documents then fail one
    check deep inside the parser, which is where crashes hide."""
    doc = draw(good_documents())
    for _ in range(draw(st.integers(0, 3))):
        paths = [p for p, _ in _paths(doc) if p]
        op = draw(st.integers(0, 4))
        if op <= 1 and paths:
            _set(doc, draw(st.sampled_from(paths)), draw(hostile))
        elif op == 2:
            tables = [p for p, v in _paths(doc) if isinstance(v, dict)]
            where = draw(st.sampled_from(tables))
            node = doc
            for k in where:
                node = node[k]
            node[draw(st.one_of(st.sampled_from(SETTING_NAMES + sorted(RUN_SPECS) + ["grid", "random", "group",
                                                                                    "family", "label"]), text))] = draw(
                st.one_of(hostile, good_setting(draw(st.sampled_from(SETTING_NAMES)))))
        elif op == 3 and paths:
            p = draw(st.sampled_from(paths))
            node = doc
            for k in p[:-1]:
                node = node[k]
            del node[p[-1]]
        else:  # a run-level key with a hostile value
            doc[draw(st.sampled_from(sorted(RUN_SPECS)))] = draw(st.one_of(hostile, st.sampled_from(
                [2**31, 2**32, 10**12, 1e308, 1e-320, 5e-324, -0.0])))
    return doc


# ---------------------------------------------------------------- the property
# A folder that is never created: preflight only looks at it (check_out needs a writable parent).
_ROOT = Path(tempfile.gettempdir()).resolve() / "jaxik-fuzz-never-written"
def check_outcome(parse):
    """``parse()`` returns a usable sweep or raises a one-line SweepError; nothing else."""
    try:
        sw = parse()
    except SweepError as e:
        msg = str(e)
        assert msg and "\n" not in msg and "Traceback" not in msg, msg
        return None
    sw.build_settings()  # values that pass validation must not fail later (issue 10, item 7)
    sw.fingerprint()
    # Everything jaxik.run_sweep checks before it creates the folder passes too, and the
    # default folder of the sweep's name is one folder right under runs/ (item 1).
    out = R.default_out(sw, _ROOT)
    assert out.parent == _ROOT and out.name.startswith(sw.name) and "/" not in sw.name
    try:
        assert R.preflight(sw, out, max_rows=10**6) == out
    except FolderError as e:  # too large (rows, or a solver's grid): refused in one line, like a bad file
        assert "\n" not in str(e) and (str(e).startswith("the run is too large for --max-rows 1,000,000")
                                       or "a solver's grid of" in str(e)), str(e)
    assert not out.exists()
    return sw


@FUZZ
@given(documents())
def test_random_documents_parse_or_are_refused_in_one_line(doc):
    src = dumps(doc)
    assert tomllib.loads(src) is not None  # the writer itself produces valid TOML
    sw = check_outcome(lambda: jaxik.parse_sweep(src, "fuzz.toml"))
    if sw is not None:
        assert len(sw.settings) == count_settings(tomllib.loads(src))


@FUZZ
@given(st.text(max_size=200))
def test_random_text_parses_or_is_refused_in_one_line(src):
    check_outcome(lambda: jaxik.parse_sweep(src, "fuzz.toml"))


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


@FUZZ
@given(st.binary(max_size=64), documents())
@example(b"\xff\xfe", {})  # not UTF-8
@example(b"\xef\xbb\xbf", {"trajectories": 2})  # a UTF-8 byte-order mark
def test_sweep_files_of_any_bytes_load_or_are_refused_in_one_line(sweep_dir, junk, doc):
    f = sweep_dir / "sweep.toml"
    f.write_bytes(junk + dumps(doc).encode())
    check_outcome(lambda: jaxik.load_sweep(f))


def accepted_problems(sw) -> list[str]:
    """What an accepted sweep holds that it should not (issue 10, items 5 and 8): each an
    input the parser should have refused rather than coerced."""
    import dataclasses

    bad = []
    if not 0 <= sw.seed < 2**32:
        bad.append(f"seed {sw.seed} outside [0, 2**32)")
    if not 1 <= sw.trajectories <= 2**31 - 1:
        bad.append(f"trajectories {sw.trajectories} beyond the int32 ids")
    for st_ in sw.settings:
        if not isinstance(st_.get("label", ""), str):
            bad.append(f"label {st_['label']!r} is not a string")
    for fam in sw.families:
        for f in dataclasses.fields(fam):
            v = getattr(fam, f.name)
            leaves = dataclasses.astuple(v) if dataclasses.is_dataclass(v) else v if isinstance(v, tuple) else (v,)
            for x in leaves:
                for y in (x if isinstance(x, tuple) else (x,)):
                    if isinstance(y, (bool, str)) or not isinstance(y, (int, float)):
                        bad.append(f"{fam.name}.{f.name} holds {y!r}, not a number")
                    elif not math.isfinite(y):
                        bad.append(f"{fam.name}.{f.name} holds {y!r}")
            if f.name in ("segments", "waypoints") and (isinstance(v, bool) or not isinstance(v, int)):
                bad.append(f"{fam.name}.{f.name} = {v!r} is not an integer")
            if f.name == "orientation" and not all(0.0 <= float(x) <= 1.0 for x in v.start):
                bad.append(f"{fam.name}.orientation.start = {v.start!r} beyond [0, 1]")
    return bad


@FUZZ
@given(documents())
def test_accepted_sweeps_hold_only_valid_values(doc):
    try:
        sw = jaxik.parse_sweep(dumps(doc), "fuzz.toml")
    except SweepError:
        return
    assert accepted_problems(sw) == []


# Inputs the parser must refuse rather than coerce (each class the fuzzing or issue 10 found).


@pytest.mark.parametrize("src", [
    "seed = -1\n",
    "seed = 4294967296\n",
    "trajectories = 1_000_000_000_000\n",
    "[[group]]\nlabel = [1, 2]\n",
    "[[group]]\nlabel = 1979-05-27\n",
    "[[group]]\nlabel = 'a'\n[[group]]\nlabel = 2\n",
    "[family]\nname = 'seed_like'\nlength = ['1', '2']\n",
    "[family]\nname = 'seed_like'\nlength = [true, 2.0]\n",
    "[family]\nname = 'spline'\nwaypoints = 2.5\n",
    "[family]\nname = 'seed_like'\nsegments = true\n",
    "[family]\nname = 'seed_like'\norientation = {start = [0.5, 2.0]}\n",
    "[family]\nname = 'seed_like'\nlength = [1.0, 1e39]\n",
    "[family]\nname = 'seed_like'\nlength = [1.0, inf]\n",
    "J_th = 0.9\n[grid]\nJ_th = [0.8, 0.9]\n",
    "[grid]\nJ_th = [0.8]\n[random]\nJ_th = {low = 0.1, high = 0.2, count = 2}\n",
    "[random]\ndq7 = {low = 0.01, high = 0.1, count = 1_000_000_000}\n",
    "duration = 1e308\ndt = 1e-300\n",
    "steps = 1_000_000_000_000\n",
    "[family]\nname = []\n",
    "settings = 3\n",
    "name = '../../tmp/evil'\n",
    "name = '/tmp/evil'\n",
    "name = 'a/b/c'\n",
    "name = \"new\\nline\"\n",
    "name = \"nul\\u0000\"\n",
    f"name = '{'x' * 300}'\n",
    "tool_speed = 1e39\n",
    "[grid]\nq7_dot = [0.1, 1e39]\n",
    "[family]\nname = 'seed_like'\norientation = {angle = [0.1, 1e39]}\n",
    # issue 17: labels are printed in the CLI's tables and the reports: no control characters
    "[[group]]\nlabel = \"title\\u001b]0;pwned\\u0007\"\n",
    "[[group]]\nlabel = \"two\\nlines\"\n",
    "[[group]]\nlabel = \"tab\\there\"\n",
    # a dt that rounds away in the sweep's dtype (every row "clean" with NaN metrics)
    "dt = 1e-300\nsteps = 5\n",
    "dt = 1e-40\nsteps = 5\n",
    "dt = 1e-320\nsteps = 5\ndtype = 'float64'\n",
    "dt = 1e38\nsteps = 3001\n",
    "steps = 33_554_433\n",
])
def test_invalid_inputs_are_refused(src):
    with pytest.raises(SweepError) as e:
        jaxik.parse_sweep(src, "fuzz.toml")
    assert str(e.value).startswith("fuzz.toml: ") and "\n" not in str(e.value)


# Cases the random search found once, kept so that each class stays covered every run.
@pytest.mark.parametrize("src", [
    "settings = 3\n",  # settings that are not a table
    "settings = [1, 2]\n",
    "[[group]]\nlabel = [1, 2]\n",  # a list label
    "[[group]]\nlabel = 1979-05-27\n",  # a date label
    "[[group]]\nlabel = 'a'\n[[group]]\nlabel = 2\n",  # mixed label types
    "duration = 1e308\ndt = 1e-300\n",  # steps overflow
    "steps = 1_000_000_000_000_000_000_000\n",  # steps beyond int64
    "seed = 4294967296\n",  # seed >= 2**32
    "seed = 18446744073709551616\n",
    "dt = 5e-324\n",  # duration / dt overflows
    "trajectories = 1_000_000_000_000\n",  # beyond the kernel's int32 ids
    "[random]\ndq7 = {low = 0.01, high = 0.1, count = 1_000_000_000}\n",  # refused before drawing
    "[grid]\nJ_th = [0.1, 0.2]\n[random]\nq7_dot = {low = 0.1, high = 0.2, count = 1_000_000_000_000}\n",
    "[family]\nname = 'seed_like'\nlength = ['1', '2']\n",  # string numbers in a family
    "[family]\nname = 'seed_like'\nlength = [true, 2.0]\n",
    "[family]\nname = 'spline'\nsegments = 2.5\n",
    "[family]\nname = 'seed_like'\nlength = [1.0, 1e39]\n",  # beyond float32
    "[family]\nname = 'seed_like'\nlength = [1.0, inf]\n",
    "[family]\nname = 'seed_like'\norientation = {start = [0.0, 2.0]}\n",
    "[family]\nname = []\n",  # an unhashable family name
    "[family]\nname = {a = 1}\n",
    "J_th = 0.9\n[grid]\nJ_th = [0.8, 0.9]\n",  # a fixed key and a grid axis of the same name
    "[[group]]\nmethod = 'fixed'\n[group.grid]\nmethod = ['relay']\n",
    "[grid]\nindicators = [['J1'], 'J2']\n",
    "[family]\nname = 'seed_like'\norientation = {probability = '0.5'}\n",
])
def test_found_cases_parse_or_are_refused_in_one_line(src):
    check_outcome(lambda: jaxik.parse_sweep(src, "fuzz.toml"))


def test_a_sweep_file_that_is_no_file_says_what_it_is(tmp_path):
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)
    for path, what in ((fifo, "a named pipe (FIFO)"), ("/dev/zero", "a character device"), (tmp_path, "a directory")):
        with pytest.raises(SweepError, match=re.escape(f"{path}: is {what}, not a sweep file")):
            jaxik.load_sweep(path)
    with pytest.raises(SweepError, match="no such sweep file"):
        jaxik.load_sweep(tmp_path / "missing.toml")


ORACLE = """
trajectories = 2
dt = 0.02
steps = 50
[[group]]
label = "fixed"
method = "fixed"
[[group]]
label = "oracle"
method = "oracle"
q7_dot = {q7_dot}
"""


def test_the_plan_counts_the_oracles_grid(tmp_path):
    from jaxik.runs import _size

    # 2·q7_max / (q7_dot·dt) = 3e6 cells per step: ~1 min of work for 2 × 50 steps, warned before computing.
    fine = jaxik.parse_sweep(ORACLE.format(q7_dot=1e-4), "fine.toml")
    with pytest.warns(_size.SizeWarning, match=r"fine\.toml: the oracle settings' grid of 3,000,\d+ cells per step"):
        R.preflight(fine, tmp_path / "never")
    assert not (tmp_path / "never").exists()
    with pytest.warns(_size.SizeWarning):
        est = _size.check_plan(fine, memory=2**40)
    assert est.grid_cells > 3e6 and est.grid_seconds > 30 and "solver's grid of 3,000," in est.describe()
    # Its memory counts too: refused as any other size, before the folder exists.
    finer = jaxik.parse_sweep(ORACLE.format(q7_dot=1e-6), "finer.toml")
    with pytest.raises(_size.SizeError, match="too large for this machine"):
        _size.check_plan(finer, memory=8 * 2**30)
    with pytest.raises(_size.SizeError, match="cell indices are int32"):
        _size.check_plan(jaxik.parse_sweep(ORACLE.format(q7_dot=1e-12), "finest.toml"), max_rows=10)
    # The default grid, and every shipped sweep (methods.toml's oracle included), pass without a warning.
    coarse = jaxik.parse_sweep(ORACLE.format(q7_dot=0.3), "coarse.toml")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _size.check_plan(coarse).grid_seconds < 1
        for f in sorted((Path(__file__).resolve().parents[1] / "sweeps").glob("*.toml")):
            _size.check_plan(jaxik.load_sweep(f), memory=2**40)
