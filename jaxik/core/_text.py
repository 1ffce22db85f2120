"""User text in and out: labels checked where they enter, every user string escaped where
it leaves (Markdown, the terminal).

A user string is anything a user wrote that jaxik prints or renders: a setting's
``label``, the sweep's ``name`` and ``description``, a family name, a folder name, and
any string column of a runs table handed to ``python -m reports``. Where a sweep file
gives one, :func:`check_label` refuses control characters (as :func:`jaxik.runs._folder.check_name`
does for the name). Where one is written out, :func:`md_text` (Markdown: ``report.md``,
the recordings' documents) and :func:`terminal_text` (the CLI's tables) make it inert,
whatever it holds: a table built by another program never went through the checks.
"""

from __future__ import annotations

import re


def check_label(where: str, value) -> str:
    """``value`` if it is a string of printable characters, else ``ValueError`` naming
    ``where`` and the first offending character (a newline, a tab, ESC, ...)."""
    if not isinstance(value, str):
        raise ValueError(f"{where} = {value!r}: must be a string")
    if not value.isprintable():
        bad = next(c for c in value if not c.isprintable())
        raise ValueError(f"{where} = {value!r}: must hold only printable characters, found {bad!r}")
    return value


def terminal_text(value) -> str:
    """``str(value)`` with every non-printable character (ESC, newline, ...) shown as its
    Python escape (``\\x1b``), so that printing it cannot move the cursor, split a line or
    set the terminal's title."""
    s = str(value)
    if s.isprintable():
        return s
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in s)


# Markdown's inline syntax that a plain string must not start: raw HTML and autolinks
# (< >, and & for entities), code spans (`), links and images ([text](url), [text][ref]),
# and the backslash that would escape our own escapes. The three HTML characters become
# entities (Markdown renders them as the characters); the others get a backslash.
_MD_HTML = {"&": "&amp;", "<": "&lt;", ">": "&gt;"}
_MD_LINK = re.compile(r"\](?=[(\[])")


def md_text(value) -> str:
    """``str(value)`` as inert Markdown text: rendered, it shows exactly the string.

    HTML-significant characters become entities, backticks and backslashes are escaped,
    a ``]`` followed by ``(`` or ``[`` is escaped so no link or image can form, and line
    breaks and other control characters are shown as escapes (one line stays one line).
    Table cells also need ``|`` escaped (:func:`md_cell`)."""
    s = terminal_text(str(value).replace("\\", "\\\\"))
    s = "".join(_MD_HTML.get(c, c) for c in s).replace("`", "\\`")
    return _MD_LINK.sub("\\]", s)


def md_cell(value) -> str:
    """:func:`md_text` for a Markdown table cell (``|`` escaped too)."""
    return md_text(value).replace("|", "\\|")
