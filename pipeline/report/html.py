"""HTML building blocks of the report: every string from data is escaped here.

Sections are made of blocks (paragraphs, tables, figures, key-value lists), each returned
as an HTML fragment whose text went through `html.escape`. Figures are PNG bytes embedded
as data: URIs; the CSS is inline; nothing refers to the network.
"""
from __future__ import annotations

import base64
import html
import io
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any


def esc(value: Any) -> str:
    """Text for HTML content or an attribute value (quotes escaped too)."""
    return html.escape(str(value), quote=True)


def fmt(value: Any, digits: int = 4) -> str:
    """A table cell's text: numbers to `digits` significant digits, None as a dash."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "∞" if value > 0 else "−∞"
        if value == 0:
            return "0"
        if 1e-3 <= abs(value) < 1e6:
            return f"{value:.{digits}g}"
        return f"{value:.{digits - 1}e}"
    return str(value)


def para(text: str, cls: str = "") -> str:
    attr = f' class="{esc(cls)}"' if cls else ""
    return f"<p{attr}>{esc(text)}</p>"


def heading(text: str, level: int = 3) -> str:
    return f"<h{level}>{esc(text)}</h{level}>"


def table(columns: Sequence[str], rows: Iterable[Sequence[Any]], caption: str = "",
          limit: int = 400) -> str:
    """A table; cells are formatted with `fmt` and escaped. At most `limit` rows shown."""
    rows = list(rows)
    head = "".join(f"<th>{esc(c)}</th>" for c in columns)
    body = "".join("<tr>" + "".join(f"<td>{esc(fmt(v))}</td>" for v in row) + "</tr>"
                   for row in rows[:limit])
    more = ""
    if len(rows) > limit:
        more = f'<tr><td colspan="{len(columns)}">… and {len(rows) - limit} more rows</td></tr>'
    # the caption sits above the table rather than in it, so a narrow table does not
    # squeeze it into a column
    cap = f'<div class="tcap">{esc(caption)}</div>' if caption else ""
    return f"{cap}<table><thead><tr>{head}</tr></thead><tbody>{body}{more}</tbody></table>"


def kv(pairs: Mapping[str, Any], caption: str = "") -> str:
    """A two-column table of names and values."""
    return table(("name", "value"), ((k, _short(v)) for k, v in pairs.items()), caption)


def figure(png: bytes, caption: str) -> str:
    """A PNG embedded as a data: URI, with its caption."""
    if png[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError("figure: not PNG data")
    data = base64.b64encode(png).decode("ascii")
    return (f'<figure><img alt="{esc(caption)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{esc(caption)}</figcaption></figure>")


def details(summary: str, blocks: list[str]) -> str:
    """Blocks folded away under a summary line (HTML's own <details>, no script)."""
    return f"<details><summary>{esc(summary)}</summary>\n" + "\n".join(blocks) + "\n</details>"


def png_of(fig) -> bytes:
    """The PNG bytes of a matplotlib Figure (Agg canvas, no global backend change)."""
    # matplotlib is heavy: imported when a figure is drawn
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return buf.getvalue()


def new_figure(width: float = 7.0, height: float = 3.5):
    from matplotlib.figure import Figure     # heavy: imported when a figure is drawn

    return Figure(figsize=(width, height), layout="constrained")


def _short(v: Any, n: int = 300) -> Any:
    if isinstance(v, (int, float, bool)) or v is None:
        return v
    text = v if isinstance(v, str) else repr(v)
    return text if len(text) <= n else text[:n] + " …"


@dataclass
class Section:
    """One section of the report: ok with blocks, or not run with the reason."""

    key: str
    title: str
    blocks: list[str] = field(default_factory=list)
    not_run: str = ""            # why the section has no input; empty when it ran

    @property
    def status(self) -> str:
        return f"not run: {self.not_run}" if self.not_run else "ok"

    def html(self) -> str:
        body = (f'<p class="notrun">not run: {esc(self.not_run)}</p>' if self.not_run
                else "\n".join(self.blocks))
        return (f'<section id="sec-{esc(self.key)}"><h2>{esc(self.title)}</h2>\n'
                f"{body}\n</section>")


CSS = """
body { font-family: "DejaVu Sans", Helvetica, Arial, sans-serif; margin: 0 auto;
       max-width: 1100px; padding: 1em 2em; color: #222; line-height: 1.4; }
h1 { font-size: 1.7em; border-bottom: 2px solid #345; padding-bottom: .2em; }
h2 { font-size: 1.3em; margin-top: 2em; border-bottom: 1px solid #bbb; }
h3 { font-size: 1.05em; margin-bottom: .3em; }
nav ol { columns: 2; }
table { border-collapse: collapse; margin: .2em 0 1.2em; font-size: .88em; }
.tcap { font-weight: bold; margin-top: .8em; }
th, td { border: 1px solid #ccc; padding: .15em .5em; text-align: left; vertical-align: top; }
th { background: #eef1f4; }
tbody tr:nth-child(even) { background: #fafafa; }
figure { margin: 1em 0; }
figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: .85em; color: #555; }
.notrun { color: #a33; font-style: italic; }
details { margin: .6em 0 1.2em; }
summary { cursor: pointer; color: #345; }
.note { color: #555; font-size: .9em; }
code { background: #f3f3f3; padding: 0 .2em; }
"""


def page(title: str, subtitle: str, sections: Sequence[Section]) -> str:
    """The whole document."""
    toc = "".join(f'<li><a href="#sec-{esc(s.key)}">{esc(s.title)}</a>'
                  f'{" (not run)" if s.not_run else ""}</li>' for s in sections)
    body = "\n".join(s.html() for s in sections)
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<title>{esc(title)}</title>\n<style>{CSS}</style>\n</head>\n<body>\n"
            f"<h1>{esc(title)}</h1>\n{para(subtitle, 'note')}\n"
            f"<nav><ol>{toc}</ol></nav>\n{body}\n</body>\n</html>\n")
