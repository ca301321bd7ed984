"""The report as one self-contained HTML page: inline CSS, images as PNG data URIs, no script, no
font or link to fetch, so it opens offline in any browser and prints (A4 or Letter) on at most
four pages. Every text is escaped; the page is UTF-8 bytes ending in a newline, ready to sign."""

from __future__ import annotations

import base64
from html import escape
from itertools import groupby

import numpy as np

from meshmark.pipeline.report.evidence import Evidence, Picture, Row
from meshmark.pipeline.report.plots import agreement_colours
from meshmark.pipeline.version import meshmark_version

CSS = """
:root { color-scheme: light; }
* { box-sizing: border-box; }
body { font: 14px/1.45 -apple-system, "Segoe UI", Roboto, "DejaVu Sans", Arial, sans-serif;
  color: #1f2933; background: #fff; margin: 0 auto; max-width: 60rem; padding: 1.5rem; }
h1 { font-size: 1.35rem; margin: 0 0 .2rem; }
h2 { font-size: 1.05rem; margin: 1.4rem 0 .5rem; border-bottom: 1px solid #cbd2d9;
  padding-bottom: .15rem; }
.meta { color: #616e7c; font-size: .85rem; margin: 0 0 1rem; }
.verdict { font-size: 1.08rem; padding: .8rem 1rem; border-radius: 6px; margin: .6rem 0; }
.verdict.match { background: #e3f9e5; border-left: 6px solid #1b7f4c; }
.verdict.no_match { background: #f5f7fa; border-left: 6px solid #52606d; }
ul.reasons { margin: .3rem 0 .8rem 1.2rem; padding: 0; }
table { border-collapse: collapse; width: 100%; margin: .3rem 0 .6rem; font-size: .86rem; }
th, td { text-align: left; vertical-align: top; padding: .25rem .5rem;
  border-bottom: 1px solid #e4e7eb; }
th { color: #52606d; font-weight: 600; white-space: nowrap; }
td.value { font-family: "DejaVu Sans Mono", Menlo, Consolas, monospace; font-size: .8rem;
  word-break: break-all; }
td.note { color: #616e7c; font-size: .8rem; }
figure { margin: .6rem 0; break-inside: avoid; page-break-inside: avoid; }
figure img { display: block; max-width: 100%; height: auto; border: 1px solid #e4e7eb; }
figcaption { font-size: .8rem; color: #52606d; margin-top: .2rem; }
figcaption b { color: #1f2933; }
.row { display: flex; gap: 1rem; break-inside: avoid; page-break-inside: avoid; }
.row figure { flex: 1 1 0; }
.legend { display: flex; align-items: center; gap: .5rem; font-size: .75rem; color: #52606d; }
.legend .bar { width: 14rem; height: .7rem; border: 1px solid #cbd2d9; }
code { font-family: "DejaVu Sans Mono", Menlo, Consolas, monospace; font-size: .78rem;
  background: #f5f7fa; padding: .05rem .2rem; word-break: break-all; }
.notes { font-size: .8rem; color: #8d2b0b; }
footer { margin-top: 1.2rem; font-size: .75rem; color: #7b8794; }
@page { size: auto; margin: 12mm; }
@media print {
  body { max-width: none; padding: 0; font-size: 9.5px; }
  h2 { margin-top: .7rem; break-after: avoid; page-break-after: avoid; }
  figure img { max-height: 62mm; width: auto; }
  .row figure img { max-height: 58mm; }
  figure.chart img { max-height: 50mm; }
  th, td { padding: .12rem .4rem; }
  td.note { font-size: .72rem; }
}
"""


def _rows(rows: list[Row], *, notes: bool = True) -> str:
    out = ["<table>"]
    for r in rows:
        out.append(
            f'<tr><th>{escape(r.label)}</th><td class="value">{escape(r.value)}</td>'
            + (f'<td class="note">{escape(r.note)}</td>' if notes else "")
            + "</tr>"
        )
    out.append("</table>")
    return "\n".join(out)


def _figure(p: Picture) -> str:
    data = base64.b64encode(p.png).decode("ascii")
    kind = ' class="chart"' if p.group == "chart" else ""
    return (
        f'<figure{kind}><img src="data:image/png;base64,{data}" alt="{escape(p.alt)}">'
        f"<figcaption><b>{escape(p.title)}.</b> {escape(p.caption)}</figcaption></figure>"
    )


def _legend() -> str:
    stops = []
    for t in (-1.0, -0.5, 0.0, 0.5, 1.0):
        r, g, b = (agreement_colours(np.array([t]), np.ones(1))[0] * 255).round().astype(int)
        stops.append(f"rgb({r},{g},{b}) {int((t + 1) * 50)}%")
    return (
        '<div class="legend"><span>disagrees</span>'
        f'<span class="bar" style="background: linear-gradient(to right, {", ".join(stops)})">'
        '</span><span>agrees</span><span style="background:#e6e6e6;padding:0 .4rem">not read'
        "</span></div>"
    )


def page(evidence: Evidence) -> bytes:
    """The UTF-8 bytes of the report's page (ending in a newline)."""
    e = evidence
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f'<meta name="generator" content="meshmark {escape(meshmark_version())}">',
        f"<title>{escape(e.title)}</title><style>{CSS}</style></head><body>",
        f"<h1>{escape(e.title)}</h1>",
        f'<p class="meta">Generated {escape(e.generated_at)} by meshmark '
        f"{escape(meshmark_version())}. Signed: see \u201cHow to check this\u201d.</p>",
        f'<p class="verdict {escape(e.verdict)}" id="verdict">{escape(e.sentence)}</p>',
    ]
    if e.reasons:
        parts.append(
            '<ul class="reasons" id="reasons">'
            + "".join(f"<li>{escape(r)}</li>" for r in e.reasons)
            + "</ul>"
        )
    if e.colluders:
        parts += [
            '<h2 id="collusion">Why each customer is named</h2>',
            f'<p class="meta">{escape(e.colluders_note)}</p>',
            _rows(e.colluders),
        ]
    parts += ["<h2>The figures</h2>", _rows(e.figures)]
    pictures = list(e.pictures)
    if pictures:
        parts.append("<h2>What the scan saw</h2>")
        for group, members in groupby(pictures, key=lambda p: p.group):
            items = list(members)
            if group == "models" and len(items) > 1:
                parts.append('<div class="row">' + "".join(_figure(p) for p in items) + "</div>")
            else:
                for p in items:
                    parts.append(_figure(p))
                    if p.title == "Where the mark was read" and e.cell_map:
                        parts.append(_legend())
    if e.notes:
        parts.append('<p class="notes">' + " ".join(escape(n) for n in e.notes) + "</p>")
    if e.candidates:
        parts += [
            "<h2>Candidates</h2>",
            "<table><tr><th>candidate</th><th>asset</th><th>bits agreeing</th><th>erased</th>"
            "<th>false-alarm probability</th><th>verdict</th></tr>",
            *(
                "<tr>" + "".join(f"<td>{escape(v)}</td>" for v in row) + "</tr>"
                for row in e.candidates
            ),
            "</table>",
            f'<p class="meta">{escape(e.candidates_note)}</p>',
        ]
    parts += [
        "<h2>Chain of custody</h2>",
        _rows(e.custody),
        "<h2>How to check this</h2>",
        "<table>"
        + "".join(
            f"<tr><th>{escape(r.label)}</th><td><code>{escape(r.value)}</code></td>"
            f'<td class="note">{escape(r.note)}</td></tr>'
            for r in e.checks
        )
        + "</table>",
        "<h2>What the numbers mean</h2>",
        "<table>"
        + "".join(
            f'<tr><th>{escape(r.label)}</th><td class="note">{escape(r.note)}</td></tr>'
            for r in e.meanings
        )
        + "</table>",
        "<h2>Method</h2><ul>" + "".join(f"<li>{escape(r)}</li>" for r in e.references) + "</ul>",
        "<footer>This page is self-contained: it loads nothing from the network. Its last line "
        "is an Ed25519 signature over every byte before it.</footer>",
        "</body></html>",
    ]
    return ("\n".join(parts) + "\n").encode("utf-8")
