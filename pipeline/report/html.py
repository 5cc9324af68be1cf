"""HTML building blocks of the report: every string from data is escaped here.

Sections are made of blocks (paragraphs, tables, figures, key-value lists), each returned
as an HTML fragment whose text went through `html.escape`. Figures are PNG bytes embedded
as data: URIs, re-encoded with a 256-colour palette (a line plot loses nothing visible and
shrinks about threefold), narrower still when they sit in a folded block; the CSS is
inline; nothing refers to the network.

Tables are designed to fit the page: numbers to 4 significant digits, a value below
`ZERO` (float round-off in the paper's units) as 0, long words wrapped, and each table in
a container that scrolls sideways on its own should it still be wider than the page, so
the page itself never is.
"""
from __future__ import annotations

import base64
import html
import io
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from washlab.pipeline.figures.files import palette_png, png_bytes


def esc(value: Any) -> str:
    """Text for HTML content or an attribute value (quotes escaped too)."""
    return html.escape(str(value), quote=True)


# below this a value in the paper's units (mm, N, deg, %, a score) is round-off, not a
# measurement: 2.7e-14 mm is a cosine of 90 degrees times a radius
ZERO = 1e-12
# width in pixels a figure is embedded at: folded-away figures are opened one at a time to
# be glanced at, the others are read at the page's width
FOLDED_WIDTH = 640
PAGE_WIDTH = 1100


def fmt(value: Any, digits: int = 4) -> str:
    """A table cell's text: numbers to `digits` significant digits, None as a dash, a value
    zero to the computation's accuracy (below `ZERO`) as 0."""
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
        if abs(value) < ZERO:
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


LONG_WORD = 24      # a word longer than this (a path, a hash) may be broken anywhere


def _td(v: Any) -> str:
    # numbers right-aligned, so that a column of them reads by magnitude
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return f'<td class="n">{esc(fmt(v))}</td>'
    text = fmt(v)
    if any(len(w) > LONG_WORD for w in text.split()):
        return f'<td class="long">{esc(text)}</td>'
    return f"<td>{esc(text)}</td>"


def table(columns: Sequence[str], rows: Iterable[Sequence[Any]], caption: str = "",
          limit: int = 400, more: str = "") -> str:
    """A table; cells are formatted with `fmt` and escaped. At most `limit` rows shown.
    `more`: a section key, linked from the caption ("details")."""
    rows = list(rows)
    head = "".join(f"<th>{esc(c)}</th>" for c in columns)
    body = "".join("<tr>" + "".join(_td(v) for v in row) + "</tr>" for row in rows[:limit])
    rest = ""
    if len(rows) > limit:
        rest = f'<tr><td colspan="{len(columns)}">… and {len(rows) - limit} more rows</td></tr>'
    # the caption sits above the table rather than in it, so a narrow table does not
    # squeeze it into a column
    tail = f' <span class="more">({link(more, "details")})</span>' if more else ""
    cap = f'<div class="tcap">{esc(caption)}{tail}</div>' if caption else ""
    return (f'{cap}<div class="tw"><table><thead><tr>{head}</tr></thead><tbody>{body}{rest}'
            f"</tbody></table></div>")


def kv(pairs: Mapping[str, Any], caption: str = "") -> str:
    """A two-column table of names and values."""
    return table(("name", "value"), ((k, _short(v)) for k, v in pairs.items()), caption)


def figure(png: bytes, caption: str, width: int = PAGE_WIDTH) -> str:
    """A PNG embedded as a data: URI (`compact`: at most `width` pixels wide), with its
    caption."""
    if png[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError("figure: not PNG data")
    data = base64.b64encode(compact(png, width)).decode("ascii")
    return (f'<figure><img alt="{esc(caption)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{esc(caption)}</figcaption></figure>")


def compact(png: bytes, width: int = PAGE_WIDTH) -> bytes:
    """`png` at most `width` pixels wide with a 256-colour palette, or `png` itself when
    that is not smaller (a figure already made small at its source)."""
    from PIL import Image        # matplotlib's own dependency; heavy: imported when needed

    with Image.open(io.BytesIO(png)) as im:
        # a transparent figure on the page's white, not on black
        rgba = im.convert("RGBA")
    rgb = Image.alpha_composite(Image.new("RGBA", rgba.size, "white"), rgba).convert("RGB")
    if rgb.width > width:
        rgb = rgb.resize((width, max(1, round(rgb.height * width / rgb.width))), Image.LANCZOS)
    small = palette_png(rgb)
    return small if len(small) < len(png) else png


def details(summary: str, blocks: list[str]) -> str:
    """Blocks folded away under a summary line (HTML's own <details>, no script)."""
    return f"<details><summary>{esc(summary)}</summary>\n" + "\n".join(blocks) + "\n</details>"


def link(key: str, text: str) -> str:
    """A link to section `key` of the report."""
    return f'<a href="#sec-{esc(key)}">{esc(text)}</a>'


def png_of(fig) -> bytes:
    """The PNG bytes of a matplotlib Figure, compact as the stages' figures are
    (washlab.pipeline.figures.files.png_bytes: Agg canvas, palette PNG)."""
    return png_bytes(fig)


def new_figure(width: float = 7.0, height: float = 3.5):
    from matplotlib.figure import Figure     # heavy: imported when a figure is drawn

    return Figure(figsize=(width, height), layout="constrained")


def _short(v: Any, n: int = 300) -> Any:
    if isinstance(v, (int, float, bool)) or v is None:
        return v
    text = v if isinstance(v, str) else plain(v)
    return text if len(text) <= n else text[:n] + " …"


def plain(v: Any) -> str:
    """A nested value as words, never as a JSON or Python literal: `a = 1; b = x, y`."""
    if isinstance(v, dict):
        return "; ".join(f"{k} = {plain(x)}" for k, x in v.items()) or "none"
    if isinstance(v, (list, tuple)):
        return ", ".join(plain(x) for x in v) or "none"
    return fmt(v)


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
#sec-summary h2 { margin-top: .6em; }
h1 { margin: .2em 0; }
h3 { font-size: 1.05em; margin-bottom: .3em; }
nav ol { columns: 3; font-size: .9em; margin: .3em 0; }
table { border-collapse: collapse; margin: .2em 0 1.2em; font-size: .88em; }
.tcap { font-weight: bold; margin-top: .8em; }
th, td { border: 1px solid #ccc; padding: .15em .5em; text-align: left; vertical-align: top;
         overflow-wrap: break-word; }
td.long { overflow-wrap: anywhere; min-width: 14em; }
td.n { text-align: right; white-space: nowrap; font-variant-numeric: tabular-nums; }
th { max-width: 14em; }
.tw { max-width: 100%; overflow-x: auto; }
.verdict { background: #f6f8fa; border: 1px solid #cdd5dd; padding: .2em 1em; font-size: .95em; }
.verdict table { margin: .1em 0 .4em; }
.verdict .tcap { margin-top: .4em; }
.verdict p { margin: .3em 0; }
.more { font-weight: normal; font-size: .9em; }
.gap { color: #a33; }
.runfig { display: flex; flex-wrap: wrap; gap: 1em; }
.runfig figure { flex: 1 1 480px; min-width: 0; }
th { background: #eef1f4; }
tbody tr:nth-child(even) { background: #fafafa; }
figure { margin: 1em 0; }
figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: .85em; color: #555; }
.notrun { color: #a33; font-style: italic; }
details { margin: .6em 0 1.2em; }
summary { cursor: pointer; color: #345; }
.note { color: #555; font-size: .9em; }
p.lead { font-weight: bold; }
code { background: #f3f3f3; padding: 0 .2em; }
"""


def page(title: str, subtitle: str, sections: Sequence[Section]) -> str:
    """The whole document: the first section (the summary) on the first screen, then the
    table of contents, then the other sections."""
    toc = "".join(f'<li><a href="#sec-{esc(s.key)}">{esc(s.title)}</a>'
                  f'{" (not run)" if s.not_run else ""}</li>' for s in sections)
    first = sections[0].html() if sections else ""
    body = "\n".join(s.html() for s in sections[1:])
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<title>{esc(title)}</title>\n<style>{CSS}</style>\n</head>\n<body>\n"
            f"<h1>{esc(title)}</h1>\n{para(subtitle, 'note')}\n{first}\n"
            f'<nav><div class="tcap">Contents</div><ol>{toc}</ol></nav>'
            f"\n{body}\n</body>\n</html>\n")
