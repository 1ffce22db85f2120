"""One document model, two renderings: Markdown (figures as linked PNG files) and a
self-contained HTML page (the same PNGs embedded as base64 data URIs).

The blocks hold plain text, whatever it quotes (labels, family and folder names come
from the user or from any runs table): each rendering escapes every text for its format,
HTML with :func:`html.escape`, Markdown with :func:`jaxik.core._text.md_text` (no raw HTML,
code span, link or image can form, and a line stays one line)."""

from __future__ import annotations

import base64
import html

from jaxik.core._text import md_cell, md_text

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1200px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.45}
h1{font-size:1.6em}h2{border-bottom:1px solid #ddd;padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;font-size:.8em;width:100%}
th,td{border:1px solid #ccc;padding:.25em .4em;text-align:right}
th{white-space:normal;vertical-align:bottom}td{white-space:normal}
th{background:#f3f3f3}td.l,th.l{text-align:left}
figure{margin:1em 0}figure img{max-width:100%}figcaption{font-size:.85em;color:#555}
.pair{display:flex;flex-wrap:wrap;gap:1em}.pair figure{flex:1 1 480px}
.note{color:#666;font-style:italic}
"""


class Doc:
    """A list of blocks: headings, paragraphs, lists, tables, figures and notes."""

    def __init__(self):
        self.blocks: list[tuple] = []

    def h(self, level: int, text: str):
        self.blocks.append(("h", level, text))

    def p(self, text: str):
        self.blocks.append(("p", text))

    def note(self, text: str):
        self.blocks.append(("note", text))

    def ul(self, items):
        self.blocks.append(("ul", list(items)))

    def table(self, header, rows, left=()):
        self.blocks.append(("table", list(header), [list(r) for r in rows], set(left)))

    def figures(self, figs):
        self.blocks.append(("figs", list(figs)))


def to_markdown(doc: Doc, fig_dir: str = "figures") -> str:
    e = md_text
    out = []
    for b in doc.blocks:
        kind = b[0]
        if kind == "h":
            out.append("#" * b[1] + " " + e(b[2]))
        elif kind == "p":
            out.append(e(b[1]))
        elif kind == "note":
            out.append(f"> {e(b[1])}")
        elif kind == "ul":
            out.append("\n".join(f"- {e(t)}" for t in b[1]))
        elif kind == "table":
            header, rows, _ = b[1], b[2], b[3]
            lines = ["| " + " | ".join(md_cell(h) for h in header) + " |",
                     "|" + "|".join("---" for _ in header) + "|"]
            lines += ["| " + " | ".join(md_cell(c) for c in r) + " |" for r in rows]
            out.append("\n".join(lines))
        elif kind == "figs":  # a figure's alt text is link text: no bracket may close it early
            alt = lambda t: e(t.replace("[", "(").replace("]", ")"))  # noqa: E731
            out.append("\n\n".join(f"![{alt(f.title)}]({fig_dir}/{f.name}.png)\n\n{e(f.title)}. {e(f.caption)}"
                                   for f in b[1]))
    return "\n\n".join(out) + "\n"


def to_html(doc: Doc, title: str) -> str:
    e = html.escape
    out = ["<!DOCTYPE html>", "<html lang=\"en\"><head><meta charset=\"utf-8\">",
           f"<title>{e(title)}</title><style>{CSS}</style></head><body>"]
    for b in doc.blocks:
        kind = b[0]
        if kind == "h":
            out.append(f"<h{b[1]}>{e(b[2])}</h{b[1]}>")
        elif kind == "p":
            out.append(f"<p>{e(b[1])}</p>")
        elif kind == "note":
            out.append(f"<p class=\"note\">{e(b[1])}</p>")
        elif kind == "ul":
            out.append("<ul>" + "".join(f"<li>{e(t)}</li>" for t in b[1]) + "</ul>")
        elif kind == "table":
            header, rows, left = b[1], b[2], b[3]
            cls = lambda i: " class=\"l\"" if i in left else ""  # noqa: E731
            head = "".join(f"<th{cls(i)}>{e(str(h))}</th>" for i, h in enumerate(header))
            body = "".join("<tr>" + "".join(f"<td{cls(i)}>{e(str(c))}</td>" for i, c in enumerate(r)) + "</tr>"
                           for r in rows)
            out.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
        elif kind == "figs":
            items = []
            for f in b[1]:
                data = base64.b64encode(f.png).decode("ascii")
                items.append(f"<figure><img alt=\"{e(f.title)}\" src=\"data:image/png;base64,{data}\">"
                             f"<figcaption>{e(f.caption)}</figcaption></figure>")
            out.append(("<div class=\"pair\">" + "".join(items) + "</div>") if len(items) > 1 else items[0])
    out.append("</body></html>")
    return "\n".join(out) + "\n"
