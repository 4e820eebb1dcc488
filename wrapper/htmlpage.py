"""Self-contained HTML reports: one page shell, images embedded as base64 PNG."""
from __future__ import annotations

import base64
import html
import re
from pathlib import Path

import pandas as pd

STYLE = ("body{font-family:sans-serif;max-width:60em;margin:2em auto}table{border-collapse:collapse}"
         "td,th{border:1px solid #aaa;padding:2px 6px}pre{white-space:pre-wrap}"
         # a table wider than the text (a scaling study's 18 columns) scrolls in its own box
         ".wide{overflow-x:auto}")


def img_tag(path, alt: str) -> str:
    """An <img> carrying the PNG at ``path`` inline, so the page needs no other file."""
    data = base64.b64encode(Path(path).read_bytes()).decode()
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}" style="max-width:100%">'


def page(title: str, body: str) -> str:
    """A complete HTML document around ``body`` (already HTML)."""
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            f"<style>{STYLE}</style></head><body>{body}</body></html>\n")


def markdown_table(df: pd.DataFrame) -> str:
    """``df`` as a GitHub markdown table (floats to 4 significant digits, NaN/None as a dash)."""
    def cell(v):
        if isinstance(v, float):
            return "–" if v != v else f"{v:.4g}"
        # a "|" inside a cell (an engine's error line) is escaped, as GitHub markdown does
        return "–" if v is None else str(v).replace("|", "\\|")

    lines = ["| " + " | ".join(map(str, df.columns)) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines)


_CELL_SPLIT = re.compile(r"(?<!\\)\|")
_LINK = re.compile(r"\[([^\]]+)\]\(([^)\s]+)\)")


def _inline(text: str) -> str:
    """Escape ``text``; `code` spans become <code>, [text](relative/path) links <a>."""
    parts = html.escape(text, quote=True).split("`")
    out = "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))
    # only relative links to files beside the report (no scheme: no javascript: URLs)
    return _LINK.sub(lambda m: (f'<a href="{m.group(2)}">{m.group(1)}</a>'
                                if ":" not in m.group(2) else m.group(0)), out)


def markdown_to_html(md: str, base: Path) -> str:
    """The HTML of the markdown our reports write (headings, paragraphs, ``-`` lists,
    ``|`` tables, ``![alt](file)`` images, `code`), images embedded from ``base``.

    One source for both report files: report.md is what this turns into report.html.
    """
    out, para, rows, items = [], [], [], []

    def flush():
        if para:
            out.append(f"<p>{_inline(' '.join(para))}</p>")
            para.clear()
        if items:
            out.append("<ul>" + "".join(f"<li>{_inline(i)}</li>" for i in items) + "</ul>")
            items.clear()
        if rows:
            cells = [[c.strip().replace("\\|", "|") for c in _CELL_SPLIT.split(r.strip()[1:-1])]
                     for r in rows]
            head = "".join(f"<th>{_inline(c)}</th>" for c in cells[0])
            body = "".join("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>"
                           for r in cells[1:] if not set("".join(r)) <= set("-: "))
            out.append(f'<div class="wide"><table><tr>{head}</tr>{body}</table></div>')
            rows.clear()

    for line in md.splitlines():
        s = line.strip()
        if s.startswith("|"):
            if para or items:
                flush()
            rows.append(s)
            continue
        if rows:
            flush()
        if not s:
            flush()
        elif s.startswith("#"):
            flush()
            level = min(len(s) - len(s.lstrip("#")), 3)
            out.append(f"<h{level}>{_inline(s.lstrip('#').strip())}</h{level}>")
        elif s.startswith("![") and s.endswith(")") and "](" in s:
            flush()
            alt, src = s[2:-1].split("](", 1)
            path = Path(base) / src
            out.append(img_tag(path, alt) if path.is_file() else f"<p>(missing image {_inline(src)})</p>")
        elif s.startswith("- "):
            if para:
                flush()
            items.append(s[2:])
        else:
            para.append(s)
    flush()
    return "\n".join(out)
