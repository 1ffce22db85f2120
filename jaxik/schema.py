"""The parameter schema: every parameter declared once with :func:`param` on its field.

``python -m jaxik.schema`` prints ``docs/settings.md`` (generated from the declarations).
See :mod:`jaxik.core._schema` for the mechanism and why it was chosen.
"""

import numpy as np

from jaxik import methods
from jaxik.core._params import DEFAULT_METHOD, Settings
from jaxik.paths._families import FAMILIES, Orientation
from jaxik.core._run_keys import GROUP_SPECS, RunKeys
from jaxik.core._schema import (
    INDICATOR_NAMES,
    Range,
    Spec,
    above,
    check,
    check_value,
    closed,
    label,
    leaves,
    param,
    specs,
)

__all__ = ["INDICATOR_NAMES", "Range", "Spec", "above", "check", "check_value", "closed", "label", "leaves",
           "param", "settings_markdown", "specs"]


# ---------------------------------------------------------------- docs/settings.md
def _cell(text: str) -> str:
    return str(text).replace("|", "\\|")


def _default_text(s: Spec) -> str:
    d = s.default_value()
    if s.kind == "method":
        return DEFAULT_METHOD
    if s.kind == "indicators":
        return ", ".join(d)
    if s.kind == "text" and d == ():  # a path family's files: no default
        return "(required)"
    if s.kind == "int" and isinstance(d, str):  # a group's key: the run-level value (GROUP_SPECS)
        return d
    if isinstance(d, float) and abs(d - np.pi / 2) < 1e-12:
        return "π/2"
    return repr(d) if isinstance(d, str) else str(d)


def _table(rows) -> list[str]:
    lines = ["| key | default | range | unit | meaning |", "|---|---|---|---|---|"]
    for s in rows:
        keys = ", ".join(f"`{k}`" for k in s.sweep_keys())
        if s.kind == "method":
            rng = ", ".join(methods.names())
        else:
            rng = s.range.text() if s.range is not None else ", ".join(map(str, s.choices))
        lines.append(f"| {keys} | {_cell(_default_text(s))} | {rng} | {s.unit} | {_cell(s.doc)} |")
    return lines


def settings_markdown() -> str:
    """The text of ``docs/settings.md``, generated from the declarations."""
    out = ["# Setting keys", "",
           "Generated from the parameter declarations (`python -m jaxik.schema > docs/settings.md`);",
           "do not edit by hand. A sweep file gives the run-level keys at its top level; every other",
           "key below may be given at the top level, in `[settings]`, in a `[[group]]` or as a grid /",
           "random axis (numbers only).", "",
           "## Run-level keys", "",
           "At the top level of a sweep file only; `run_sweep.py --trajectories/--seed/--dtype` override them.", ""]
    out += _table(specs(RunKeys))
    out += ["", "## Group-level keys", "",
            "In a `[[group]]` table, for that group's settings only (the run-level declaration's range).", ""]
    out += _table(GROUP_SPECS.values())
    out += ["", "## Settings", ""]
    out += _table([s for _, s in leaves(Settings)])
    for m in methods.registered():
        out += ["", f"## Method `{m.name}`", "", m.doc.strip().splitlines()[0] if m.doc else ""]
        if m.params is not None:
            out += [""] + _table(specs(m.params))
    for name, cls in FAMILIES.items():
        rows = specs(cls)
        out += ["", f"## Path family `{name}`", ""]
        if name == "file":
            out += ["Users' own paths from CSV or Parquet files: the format and the perturbations in `docs/paths.md`.", ""]
        out += _table(rows) if rows else ["No parameters."]
    out += ["", "## Orientation (`orientation` table of `seed_like`, `spline` and `workspace`; `workspace` defaults to probability 0.5)", ""] + _table(specs(Orientation))
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    print(settings_markdown(), end="")
