"""The parameter schema: every parameter declared once with :func:`param` on its field.

``python -m jaxik.schema`` prints ``docs/settings.md`` (generated from the declarations).
See :mod:`jaxik._schema` for the mechanism and why it was chosen.
"""

from ._schema import (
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
    settings_markdown,
    specs,
)

__all__ = ["INDICATOR_NAMES", "Range", "Spec", "above", "check", "check_value", "closed", "label", "leaves",
           "param", "settings_markdown", "specs"]

if __name__ == "__main__":
    print(settings_markdown(), end="")
