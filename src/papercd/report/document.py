"""A small report document: built once, written as Markdown and as HTML.

Markdown is the source; the HTML is rendered from it by Python-Markdown (with
its ``tables`` extension) so the two cannot drift apart.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

__all__ = ["Document", "format_value"]

_CSS = """
body { font-family: -apple-system, Segoe UI, Helvetica, Arial, sans-serif; max-width: 1100px;
       margin: 2em auto; padding: 0 1em; line-height: 1.45; color: #222; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 0.88em; }
th, td { border: 1px solid #ccc; padding: 3px 7px; text-align: right; }
th { background: #f0f0f0; }
td:first-child, th:first-child { text-align: left; }
img { max-width: 100%; border: 1px solid #ddd; }
code { background: #f5f5f5; padding: 0 3px; }
"""


def format_value(v: Any, digits: int = 4) -> str:
    """Format a table cell: floats to ``digits`` significant figures, NaN as an en dash.

    Parameters
    ----------
    v : object
        The cell value.
    digits : int
        Significant figures of floats.

    Returns
    -------
    str
    """
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if math.isnan(v):
            return "–"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        if v != 0 and (abs(v) >= 1e5 or abs(v) < 1e-3):
            return f"{v:.{digits - 1}e}"
        return f"{v:.{digits}g}"
    try:
        import numpy as np

        if isinstance(v, np.floating):
            return format_value(float(v), digits)
        if isinstance(v, np.bool_):
            return format_value(bool(v))
    except ImportError:  # pragma: no cover
        pass
    return str(v).replace("|", "\\|")


class Document:
    """Accumulates headings, text, tables and figures.

    Parameters
    ----------
    title : str
        Document title (the first heading).
    """

    def __init__(self, title: str) -> None:
        self.title = title
        self.parts: list[str] = [f"# {title}\n"]

    def heading(self, text: str, level: int = 2) -> None:
        """Add a heading of the given level (2 = section)."""
        self.parts.append(f"{'#' * level} {text}\n")

    def text(self, text: str) -> None:
        """Add a paragraph (Markdown allowed)."""
        self.parts.append(text.strip() + "\n")

    def bullets(self, items: Sequence[str]) -> None:
        """Add a bulleted list."""
        self.parts.append("\n".join(f"- {i}" for i in items) + "\n")

    def table(self, rows: Sequence[dict[str, Any]] | Any, columns: Sequence[str] | None = None,
              digits: int = 4) -> None:
        """Add a table from a list of dicts or a pandas DataFrame."""
        if hasattr(rows, "to_dict"):
            rows = rows.to_dict(orient="records")
        rows = list(rows)
        if not rows:
            self.parts.append("*(no rows)*\n")
            return
        cols = list(columns) if columns is not None else list(rows[0].keys())
        lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
        for r in rows:
            lines.append("| " + " | ".join(format_value(r.get(c), digits) for c in cols) + " |")
        self.parts.append("\n".join(lines) + "\n")

    def figure(self, path: str, caption: str) -> None:
        """Add a figure by its path relative to the report."""
        self.parts.append(f"![{caption}]({path})\n\n*{caption}*\n")

    def to_markdown(self) -> str:
        """The document as Markdown."""
        return "\n".join(self.parts)

    def to_html(self) -> str:
        """The document as a standalone HTML page (figures linked by relative path)."""
        import markdown

        body = markdown.markdown(self.to_markdown(), extensions=["tables", "fenced_code"])
        return (f"<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>{self.title}</title>"
                f"<style>{_CSS}</style></head><body>\n{body}\n</body></html>\n")

    def write(self, directory: Path, stem: str = "report") -> tuple[Path, Path]:
        """Write ``stem.md`` and ``stem.html`` into ``directory``; return their paths."""
        directory = Path(directory)
        md, html = directory / f"{stem}.md", directory / f"{stem}.html"
        md.write_text(self.to_markdown(), encoding="utf-8")
        html.write_text(self.to_html(), encoding="utf-8")
        return md, html
