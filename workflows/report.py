"""Self-contained HTML reports: headings, paragraphs, tables and pictures (embedded as data URIs, so the
one file can be mailed or archived; the pictures stay beside it as files too)."""

from __future__ import annotations

import base64
import html
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from vocalgrid.datasets.files import atomic_write

__all__ = ["Heading", "Paragraph", "Table", "Picture", "write_html_report"]


@dataclass(frozen=True)
class Heading:
    text: str
    level: int = 2


@dataclass(frozen=True)
class Paragraph:
    text: str


@dataclass(frozen=True)
class Table:
    header: Sequence[str]
    rows: Sequence[Sequence[object]]
    caption: str = ""


@dataclass(frozen=True)
class Picture:
    path: Path
    caption: str = ""
    width_px: int | None = None


_MIME = {".png": "image/png", ".gif": "image/gif", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}

_STYLE = """
body { font-family: system-ui, sans-serif; max-width: 72rem; margin: 2rem auto; padding: 0 1rem; \
color: #222; }
h1 { font-size: 1.6rem; } h2 { font-size: 1.25rem; margin-top: 2rem; border-bottom: 1px solid #ddd; }
table { border-collapse: collapse; margin: 0.5rem 0 1rem; } caption { text-align: left; color: #555; }
td, th { border: 1px solid #ccc; padding: 0.25rem 0.6rem; text-align: right; } th { background: #f3f3f3; }
td:first-child, th:first-child { text-align: left; }
figure { display: inline-block; margin: 0.5rem 1rem 1rem 0; vertical-align: top; }
figcaption { color: #555; font-size: 0.9rem; max-width: 40rem; }
"""


def _cell(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return html.escape(str(value))


def _block(block: object) -> str:
    if isinstance(block, Heading):
        return f"<h{block.level}>{html.escape(block.text)}</h{block.level}>"
    if isinstance(block, Paragraph):
        return f"<p>{html.escape(block.text)}</p>"
    if isinstance(block, Table):
        head = "".join(f"<th>{html.escape(str(h))}</th>" for h in block.header)
        body = "".join("<tr>" + "".join(f"<td>{_cell(v)}</td>" for v in row) + "</tr>" for row in block.rows)
        caption = f"<caption>{html.escape(block.caption)}</caption>" if block.caption else ""
        return f"<table>{caption}<tr>{head}</tr>{body}</table>"
    if isinstance(block, Picture):
        path = Path(block.path)
        mime = _MIME.get(path.suffix.lower())
        if mime is None:
            raise ValueError(f"cannot embed {path}: not a PNG, GIF or JPEG picture")
        data = base64.b64encode(path.read_bytes()).decode("ascii")
        width = f' width="{block.width_px}"' if block.width_px else ""
        caption = f"<figcaption>{html.escape(block.caption)}</figcaption>" if block.caption else ""
        return (f'<figure><img src="data:{mime};base64,{data}" '
                f'alt="{html.escape(block.caption or path.name)}"{width}>{caption}</figure>')
    raise TypeError(f"unknown report block {type(block).__name__}")


def write_html_report(path: os.PathLike[str] | str, title: str, blocks: Sequence[object]) -> Path:
    """Write an HTML page of ``blocks``
    (:class:`Heading`, :class:`Paragraph`, :class:`Table`, :class:`Picture`)."""
    body = "\n".join(_block(b) for b in blocks)
    page = (
        f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
        f"<style>{_STYLE}</style></head><body><h1>{html.escape(title)}</h1>\n{body}\n</body></html>\n"
    )
    with atomic_write(path) as handle:
        handle.write(page)
    return Path(path)
