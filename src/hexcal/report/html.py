"""The HTML page of the calibration report: one self-contained file.

Figures are embedded as base64 PNG ``data:`` URIs and the styles are inline; a
Content-Security-Policy forbids every other source, so the page cannot fetch anything and
opens offline.
"""

from __future__ import annotations

import base64
import html

__all__ = ["page", "table", "grouped_table", "figure", "section", "esc"]

CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'"

STYLE = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 0 auto; max-width: 1000px;
       padding: 1.5em; color: #222; line-height: 1.4; }
h1 { margin-bottom: 0.2em; } h2 { border-bottom: 1px solid #ccc; padding-bottom: 0.2em; margin-top: 1.8em; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.9em; }
th, td { border: 1px solid #ddd; padding: 0.25em 0.6em; text-align: right; }
th { background: #f4f4f4; } td.name, th.name { text-align: left; font-family: monospace; }
.pass { color: #11772d; font-weight: bold; } .fail { color: #b00020; font-weight: bold; }
.verdict { font-size: 1.3em; padding: 0.4em 0.8em; display: inline-block; border-radius: 4px; }
.verdict.pass { background: #e3f5e6; } .verdict.fail { background: #fbe4e7; }
.banner { border: 2px solid; padding: 0.6em 1em; border-radius: 4px; margin: 0.8em 0; }
.banner.ok { background: #e3f5e6; border-color: #11772d; color: #0b4d1d; }
.banner.suspect { background: #fff4d6; border-color: #a86b00; color: #573800; }
.banner.failed { background: #fbe4e7; border-color: #b00020; color: #5c0010; }
.banner strong { font-size: 1.2em; }
tr.group th { text-align: left; background: #e8eef5; font-family: monospace; }
.code { font-family: monospace; font-size: 0.8em; white-space: nowrap; }
figure { margin: 1em 0; } figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { font-size: 0.9em; color: #555; } .note { color: #555; font-size: 0.9em; }
details { margin: 0.6em 0; } code { background: #f4f4f4; padding: 0 0.2em; }
@page { size: A4; margin: 14mm 12mm; }
@media print {
  body { max-width: none; padding: 0; font-size: 10pt; }
  nav { display: none; }
  h2 { break-after: avoid; page-break-after: avoid; margin-top: 1.2em; }
  figure, .banner, tr, thead, .keep { break-inside: avoid; page-break-inside: avoid; }
  thead { display: table-header-group; }
  figure img { max-height: 230mm; border: none; }
  table { width: 100%; font-size: 8.5pt; }
  .banner, .verdict, th, tr.group th { -webkit-print-color-adjust: exact; print-color-adjust: exact; }
  details > summary { display: none; }
}
"""


def esc(text) -> str:
    return html.escape(str(text), quote=True)


def table(header, rows, name_columns=(0,)) -> str:
    """An HTML table; cells are escaped, except those given as ``("html", markup)``."""

    def cell(tag, k, v):
        cls = ' class="name"' if k in name_columns else ""
        body = v[1] if isinstance(v, tuple) and v[0] == "html" else esc(v)
        return f"<{tag}{cls}>{body}</{tag}>"

    head = "".join(cell("th", k, h) for k, h in enumerate(header))
    body = "".join("<tr>" + "".join(cell("td", k, v) for k, v in enumerate(r)) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def grouped_table(header, groups) -> str:
    """An HTML table whose rows come in titled groups ``[(title, rows)]``, each under a header row;
    the first column is a name column as in :func:`table`."""
    name = ' class="name"'
    head = "".join(f"<th{name if k == 0 else ''}>{esc(h)}</th>" for k, h in enumerate(header))
    parts = []
    for title, rows in groups:
        body = "".join("<tr>" + "".join(f"<td{name if k == 0 else ''}>{esc(v)}</td>" for k, v in enumerate(r))
                       + "</tr>" for r in rows)
        parts.append(f'<tbody><tr class="group"><th colspan="{len(header)}">{esc(title)}</th></tr>{body}</tbody>')
    return f"<table><thead><tr>{head}</tr></thead>{''.join(parts)}</table>"


def figure(png: bytes, alt: str, caption: str, file_name: str) -> str:
    data = base64.b64encode(png).decode("ascii")
    return (f'<figure><img src="data:image/png;base64,{data}" alt="{esc(alt)}">'
            f"<figcaption>{esc(caption)} (also <code>figures/{esc(file_name)}.png</code> and "
            f"<code>.svg</code>)</figcaption></figure>")


def section(anchor: str, title: str, body: str) -> str:
    return f'<section id="{esc(anchor)}"><h2>{esc(title)}</h2>{body}</section>'


def page(title: str, subtitle: str, sections: list[tuple[str, str, str]]) -> str:
    """The whole document: title, a table of contents and the ``(anchor, title, body)`` sections."""
    toc = "".join(f'<li><a href="#{esc(a)}">{esc(t)}</a></li>' for a, t, _ in sections)
    body = "".join(section(a, t, b) for a, t, b in sections)
    return (
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
        f'<meta http-equiv="Content-Security-Policy" content="{CSP}">'
        '<meta name="viewport" content="width=device-width, initial-scale=1"><link rel="icon" href="data:,">'
        f"<title>{esc(title)}</title><style>{STYLE}</style></head><body>"
        f"<h1>{esc(title)}</h1><p class=\"note\">{esc(subtitle)}</p><nav><ol>{toc}</ol></nav>{body}"
        "</body></html>\n"
    )
