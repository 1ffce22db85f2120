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
import tomllib

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import jaxik
from jaxik import SweepError
from jaxik._folder import count_settings
from jaxik._sweep import RANDOM_KEYS, RUN_KEYS, SETTING_KEYS

# JAXIK_FUZZ_EXAMPLES=5000 searches deeper (by hand); the suite's default stays small.
FUZZ = settings(max_examples=int(os.environ.get("JAXIK_FUZZ_EXAMPLES", 150)), deadline=None,
                suppress_health_check=[HealthCheck.too_slow])


# ---------------------------------------------------------------- a small TOML writer
_BARE = re.compile(r"^[A-Za-z0-9_-]+$")
_ESC = {'"': '\\"', "\\": "\\\\", "\n": "\\n", "\t": "\\t", "\r": "\\r", "\b": "\\b", "\f": "\\f"}


class Raw(str):
    """A TOML literal written as is (dates and times)."""


def _str(s: str) -> str:
    return '"' + "".join(_ESC.get(c, c if c.isprintable() or c == " " else f"\\u{ord(c):04x}" if ord(c) < 0x10000
                                  else f"\\U{ord(c):08x}") for c in s) + '"'


def _key(k: str) -> str:
    return k if _BARE.match(k) else _str(k)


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

SETTING_NAMES = sorted(SETTING_KEYS)
FAMILY_KEYS = ["name", "segments", "length", "y0", "x0", "z0", "heading", "loop", "orientation", "waypoints",
               "start_x", "x", "y", "z", "bogus"]


def _small_list(elem):
    return st.lists(elem, min_size=0, max_size=3)


def setting_value(key: str):
    spec = SETTING_KEYS[key]
    if spec[0] == "method":
        good = st.sampled_from(["fixed", "relay"])
    elif spec[0] == "indicators":
        good = st.lists(st.sampled_from(["J1", "J2", "J3", "J4", "J5", "J6", "J7"]), max_size=3)
    else:
        good = st.floats(0.0, 2.0)
    return st.one_of(good, good, values)


random_axis = st.dictionaries(st.sampled_from(sorted(RANDOM_KEYS) + ["bogus"]), st.one_of(
    st.sampled_from(["uniform", "loguniform"]), st.floats(0.0, 1.0), st.integers(-2, 4),
    st.sampled_from([10**9, 10**12, 2**64]), values), max_size=5)


@st.composite
def group(draw, with_label: bool):
    g = {}
    for k in draw(st.lists(st.sampled_from(SETTING_NAMES), max_size=3, unique=True)):
        g[k] = draw(setting_value(k))
    if draw(st.booleans()):
        axes = draw(st.lists(st.sampled_from(SETTING_NAMES), max_size=3, unique=True))
        g["grid"] = {k: draw(st.one_of(_small_list(setting_value(k)), setting_value(k))) for k in axes}
    if draw(st.booleans()):
        axes = draw(st.lists(st.sampled_from(SETTING_NAMES[:12]), max_size=2, unique=True))
        g["random"] = {k: draw(st.one_of(random_axis, values)) for k in axes}
    if with_label and draw(st.booleans()):
        g["label"] = draw(st.one_of(text, values))
    if draw(st.integers(0, 5)) == 0:
        g[draw(text)] = draw(values)  # an unknown key
    return g


@st.composite
def family(draw):
    f = {}
    if draw(st.integers(0, 6)):
        f["name"] = draw(st.one_of(st.sampled_from(["seed_like", "spline", "paper"]), values))
    for k in draw(st.lists(st.sampled_from(FAMILY_KEYS[1:]), max_size=3, unique=True)):
        if k == "orientation":
            f[k] = draw(st.one_of(st.dictionaries(st.sampled_from(["probability", "start", "angle", "span", "bogus"]),
                                                  st.one_of(st.floats(-0.5, 1.5), values), max_size=3), values))
        else:
            f[k] = draw(st.one_of(st.floats(0.0, 10.0), st.lists(st.floats(0.0, 10.0), max_size=3),
                                  st.integers(-1, 20), values))
    return f


run_value = {
    "name": st.one_of(st.sampled_from(["x", "../../tmp/evil", "/abs", "a/b", "a\nb", "a\0b", "x" * 300]), text, values),
    "seed": st.one_of(st.integers(-5, 5), st.sampled_from([2**32, 2**64, -(2**63)]), values),
    "trajectories": st.one_of(st.integers(-2, 8), st.sampled_from([10**12, 2**63 - 1]), values),
    "steps": st.one_of(st.integers(-2, 50), st.sampled_from([2**63 - 1, 10**30]), values),
    "dt": st.one_of(st.floats(1e-3, 1.0), st.sampled_from([1e-320, 1e308, 0.0, -1.0]), values),
    "duration": st.one_of(st.floats(0.0, 60.0), st.sampled_from([1e308, 1e-320, math.inf]), values),
    "chunk_size": st.one_of(st.integers(-1, 64), st.sampled_from([2**63 - 1]), values),
}


@st.composite
def documents(draw):
    doc = {}
    for k in draw(st.lists(st.sampled_from(sorted(RUN_KEYS)), max_size=5, unique=True)):
        doc[k] = draw(run_value.get(k, values))
    shape = draw(st.integers(0, 4))
    if shape == 1:
        doc["family"] = draw(st.one_of(family(), values))
    elif shape == 2:
        doc["families"] = draw(st.one_of(st.lists(family(), max_size=3), values))
    if draw(st.booleans()):
        doc["settings"] = draw(st.one_of(group(False), values))
    if draw(st.booleans()):
        doc["group"] = draw(st.one_of(st.lists(group(True), max_size=3), values))
    else:
        doc.update(draw(group(False)))
    return doc


# ---------------------------------------------------------------- the property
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
])
def test_found_cases_parse_or_are_refused_in_one_line(src):
    check_outcome(lambda: jaxik.parse_sweep(src, "fuzz.toml"))
