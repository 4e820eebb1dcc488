"""Self-contained HTML reports: one page shell, images embedded as base64 PNG."""
from __future__ import annotations

import base64
import html
from pathlib import Path

import pandas as pd

STYLE = ("body{font-family:sans-serif;max-width:60em;margin:2em auto}table{border-collapse:collapse}"
         "td,th{border:1px solid #aaa;padding:2px 6px}pre{white-space:pre-wrap}")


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
        return "–" if v is None else str(v)

    lines = ["| " + " | ".join(map(str, df.columns)) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines)
