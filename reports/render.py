"""The report as a list of sections, written as a self-contained ``index.html`` and a ``report.md``."""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd


@dataclass
class Section:
    title: str
    text: str = ""
    tables: list[tuple[str, pd.DataFrame]] = field(default_factory=list)  # (caption, table)
    figures: list[tuple[str, bytes]] = field(default_factory=list)  # (file stem, PNG bytes)


def _cell(value) -> str:
    if value is None or (isinstance(value, float) and value != value):
        return "-"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


EMPTY = "(no finished trials)"


def markdown_table(table: pd.DataFrame) -> str:
    if table.empty:
        return f"_{EMPTY}_"

    def row(cells):
        return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"

    lines = [row([str(c) for c in table.columns]), row(["---"] * len(table.columns))]
    lines += [row([_cell(v) for v in values]) for values in table.itertuples(index=False)]
    return "\n".join(lines)


def html_table(table: pd.DataFrame) -> str:
    if table.empty:
        return f"<p><em>{EMPTY}</em></p>"
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in table.columns)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_cell(v))}</td>" for v in values) + "</tr>\n"
                   for values in table.itertuples(index=False))
    return f"<table>\n<thead><tr>{head}</tr></thead>\n<tbody>\n{body}</tbody>\n</table>"


STYLE = """
body { font-family: sans-serif; margin: 2em auto; max-width: 1200px; color: #222; padding: 0 1em; }
h1 { font-size: 1.6em; } h2 { font-size: 1.25em; border-bottom: 1px solid #ccc; padding-bottom: .2em; margin-top: 1.6em; }
table { border-collapse: collapse; margin: .6em 0 1.2em; font-size: .9em; }
th, td { border: 1px solid #bbb; padding: .25em .6em; text-align: left; }
th { background: #eef2f7; } tbody tr:nth-child(even) { background: #f8f8f8; }
caption { caption-side: top; text-align: left; font-weight: bold; padding: .3em 0; }
p.caption { font-weight: bold; margin-bottom: 0; }
div.figures { display: flex; flex-wrap: wrap; gap: 1em; align-items: flex-start; margin: .5em 0 1em; }
img { max-width: 100%; }
"""


def write_markdown(title: str, sections: list[Section], out: Path) -> None:
    """``report.md`` with the figures as PNG files under ``out/plots``."""
    plots = out / "plots"
    plots.mkdir(exist_ok=True)
    parts = [f"# {title}\n"]
    for s in sections:
        parts.append(f"## {s.title}\n")
        if s.text:
            parts.append(s.text + "\n")
        for caption, table in s.tables:
            parts.append((f"**{caption}**\n\n" if caption else "") + markdown_table(table) + "\n")
        for stem, png in s.figures:
            (plots / f"{stem}.png").write_bytes(png)
            parts.append(f"![{stem}](plots/{stem}.png)\n")
    (out / "report.md").write_text("\n".join(parts))


def write_html(title: str, sections: list[Section], out: Path) -> None:
    """``index.html``: one file, figures embedded as base64 PNG, no external resources."""
    parts = [f"<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
             f"<style>{STYLE}</style></head><body>", f"<h1>{html.escape(title)}</h1>"]
    for s in sections:
        parts.append(f"<h2>{html.escape(s.title)}</h2>")
        if s.text:
            parts += [f"<p>{html.escape(p)}</p>" for p in s.text.split("\n\n")]
        for caption, table in s.tables:
            if caption:
                parts.append(f"<p class='caption'>{html.escape(caption)}</p>")
            parts.append(html_table(table))
        if s.figures:
            parts.append("<div class='figures'>")
            for stem, png in s.figures:
                data = base64.b64encode(png).decode("ascii")
                parts.append(f"<img alt='{html.escape(stem)}' src='data:image/png;base64,{data}'>")
            parts.append("</div>")
    parts.append("</body></html>\n")
    (out / "index.html").write_text("\n".join(parts))
