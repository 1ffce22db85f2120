"""Hardening, round 3 (issue 17): the helpers every output shares for user text, and the
check of XLA_FLAGS before JAX starts. The folder, validation, inspect, report and sweep
classes are tested beside their kind (tests/test_faults.py, test_validation.py,
test_inspect.py, test_reports.py, test_fuzz_sweep.py)."""

from __future__ import annotations

import subprocess

import pytest

import jaxik
from jaxik.core._text import check_label, md_cell, md_text, terminal_text
from jaxik.runs import _cli as C


@pytest.mark.parametrize("text", ["a\x1b]0;title\x07", "two\nlines", "tab\there", "bell\x07", "nul\x00",
                                  "line\u2028separator"])
def test_labels_refuse_control_characters(text):
    with pytest.raises(ValueError, match=r"group\[0\]\.label = .*must hold only printable characters"):
        check_label("group[0].label", text)
    shown = terminal_text(text)
    assert shown.isprintable() and "\n" not in shown and "\x1b" not in shown


def test_markdown_text_is_inert():
    evil = "<img src=x onerror=alert(1)> &amp; `x` ![i](http://e/x.png) [l][r] \\ \x1b\nnext"
    md = md_text(evil)
    assert "<" not in md and ">" not in md and "&amp;amp;" in md
    assert "\\`x\\`" in md and "![i\\](http" in md and "[l\\][r]" in md and "\\\\" in md
    assert "\n" not in md and "\x1b" not in md
    assert md_cell("a|b") == "a\\|b"
    assert md_text("plain text, 52.2 % [49.1, 55.3] and J_th × q̇7*") == "plain text, 52.2 % [49.1, 55.3] and J_th × q̇7*"


def test_an_unknown_xla_flag_is_refused_naming_the_variable():
    with pytest.raises(jaxik.RunError) as e:
        C.check_xla_flags("--xla_jaxik_no_such_flag=1", "off")
    msg = str(e.value)
    assert msg.startswith("XLA_FLAGS = '--xla_jaxik_no_such_flag=1': XLA does not start with it (")
    assert "--xla_jaxik_no_such_flag" in msg.split("(", 1)[1] and "environment variable XLA_FLAGS" in msg
    assert "\n" not in msg
    C.check_xla_flags("", "off")  # nothing set: nothing to try


def test_the_flag_jaxik_adds_starts_xla_and_is_remembered(tmp_path, monkeypatch):
    sweep = jaxik.parse_sweep("dtype = 'float32'\n")
    assert C.fast_compile_flags(sweep, "") == C.LEGACY_FUSION  # the flag jaxik adds ...
    cache = tmp_path / "xla"
    C.check_xla_flags(C.LEGACY_FUSION, str(cache))  # ... is one this XLA knows
    assert (tmp_path / "xla_flags_ok").read_text().strip()

    def no_process(*a, **k):
        raise AssertionError("tried again")

    monkeypatch.setattr(subprocess, "run", no_process)
    C.check_xla_flags(C.LEGACY_FUSION, str(cache))  # remembered per jaxlib version: no second start
    monkeypatch.setattr(C.jaxlib, "__version__", "9.9.9")
    assert C.fast_compile_flags(sweep, "") == ""  # a jaxlib not known to take it: not added
