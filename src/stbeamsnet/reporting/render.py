"""The report as a list of blocks (headings, paragraphs, tables, images), rendered to Markdown and to one
self-contained HTML page from the same cells, so the two agree."""

from __future__ import annotations

import base64
import html
import os
import re
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Block:
    kind: str  # heading, text, table, image, code
    text: str = ""  # heading and text: inline Markdown (`code`, **bold**); image: its caption
    level: int = 2  # heading level
    header: tuple = ()  # table
    rows: tuple = ()  # table: tuples of cell strings
    path: Path | None = None  # image


def heading(text: str, level: int = 2) -> Block:
    """Return a heading block."""
    return Block("heading", text, level=level)


def text(line: str) -> Block:
    """Return a paragraph block (inline Markdown)."""
    return Block("text", line)


def table(header: list[str], rows: list[list[str]]) -> Block:
    """Return a table block of cell strings."""
    return Block("table", header=tuple(header), rows=tuple(tuple(r) for r in rows))


def image(path: Path, caption: str) -> Block:
    """Return an image block: a link in Markdown, embedded in HTML."""
    return Block("image", caption, path=Path(path))


def _number(cell: str) -> float | None:
    """Return the number in a cell (bold or code marks ignored), or None."""
    try:
        return float(cell.strip("*`"))
    except ValueError:
        return None


def numeric_columns(b: Block) -> list[bool]:
    """Return, per column of a table, whether it holds numbers (right-aligned) rather than text."""
    columns = list(zip(*b.rows)) if b.rows else [() for _ in b.header]
    return [
        any(_number(c) is not None for c in col) and all(_number(c) is not None or c in ("", "n/a", "-") for c in col)
        for col in columns
    ]


def to_markdown(blocks: list[Block], base: Path) -> str:
    """Return the blocks as Markdown; images are linked relative to `base` (the report's folder)."""
    out = []
    for b in blocks:
        if b.kind == "heading":
            out.append(f"{'#' * b.level} {b.text}")
        elif b.kind == "text":
            out.append(b.text)
        elif b.kind == "table":
            align = ["---:" if numeric else "---" for numeric in numeric_columns(b)]
            lines = ["| " + " | ".join(b.header) + " |", "|" + "|".join(align) + "|"]
            lines += ["| " + " | ".join(cell.replace("|", "\\|") for cell in row) + " |" for row in b.rows]
            out.append("\n".join(lines))
        elif b.kind == "image":
            out.append(f"![{b.text}]({os.path.relpath(b.path, base)})\n\n*{b.text}*")
    return "\n\n".join(out) + "\n"


def _inline(text_: str) -> str:
    """Return inline Markdown (`code`, **bold**) as HTML."""
    escaped = html.escape(text_, quote=False)
    escaped = re.sub(r"`([^`]+)`", r"<code>\1</code>", escaped)
    return re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", escaped)


STYLE_CSS = """body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:1em 0;font-size:0.9em}th,td{border:1px solid #ccc;padding:3px 8px}
th{background:#f3f3f3}td.num{text-align:right;font-variant-numeric:tabular-nums}
figure{margin:1em 0}img{max-width:100%}figcaption{font-size:0.9em;color:#555}code{font-size:0.9em}
div.table{overflow-x:auto}"""  # a table wider than the page (Table 2 with every method) scrolls, not spills


def to_html(blocks: list[Block]) -> str:
    """Return the blocks as one HTML page with every image embedded (base64), so it stands alone."""
    title = next((b.text for b in blocks if b.kind == "heading"), "report")
    out = [
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        f"<title>{html.escape(title)}</title>",
        f"<style>{STYLE_CSS}</style>",
        "</head>",
        "<body>",
    ]
    for b in blocks:
        if b.kind == "heading":
            out.append(f"<h{b.level}>{_inline(b.text)}</h{b.level}>")
        elif b.kind == "text":
            out.append(f"<p>{_inline(b.text)}</p>")
        elif b.kind == "table":
            cls = ["" if not numeric else ' class="num"' for numeric in numeric_columns(b)]
            out.append('<div class="table"><table>')
            out.append("<tr>" + "".join(f"<th>{_inline(c)}</th>" for c in b.header) + "</tr>")
            out += ["<tr>" + "".join(f"<td{k}>{_inline(c)}</td>" for k, c in zip(cls, row)) + "</tr>" for row in b.rows]
            out.append("</table></div>")
        elif b.kind == "image":
            data = base64.b64encode(Path(b.path).read_bytes()).decode("ascii")
            out.append(
                f'<figure><img alt="{html.escape(b.text)}" src="data:image/png;base64,{data}">'
                f"<figcaption>{_inline(b.text)}</figcaption></figure>"
            )
    out += ["</body>", "</html>"]
    return "\n".join(out) + "\n"
