"""`report.html`: one self-contained page of a run's `metrics.json`, to open offline.

Everything is inside the file: the style sheet inline, every picture a ``data:image/png;base64``
URI, no script, no font, no link to anything. A Content-Security-Policy meta tag
(``default-src 'none'; img-src data:; style-src 'unsafe-inline'``) makes the browser refuse any
fetch the page might still try, so "works offline" is enforced by the browser, not hoped for.
All text is HTML-escaped. Per phase: its title and pass/fail, a table of its metrics (value,
unit, bound and its source, pass/fail) and its pictures with their captions.
"""

from __future__ import annotations

import base64
import html
import math
from pathlib import Path

from companion.report.errors import PictureError
from companion.report.metrics import Metric, Metrics, load_metrics
from mission_io.atomic import write_text_atomic

__all__ = ["render_report", "write_report"]

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'"

_STYLE = """
body { font-family: sans-serif; margin: 2em auto; max-width: 70em; color: #222;
       background: #fff; line-height: 1.4; }
h1 { font-size: 1.6em; } h2 { font-size: 1.25em; margin-top: 2em; }
.verdict { display: inline-block; padding: 0.1em 0.6em; border-radius: 0.3em;
           font-weight: bold; color: #fff; font-size: 0.8em; vertical-align: middle; }
.pass { background: #2e7d32; } .fail { background: #c62828; } .info { background: #757575; }
table { border-collapse: collapse; margin: 0.8em 0; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: left; }
th { background: #f2f2f2; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.9em; color: #555; }
nav ul { padding-left: 1.2em; }
"""


def _verdict(passed: bool | None) -> str:
    if passed is None:
        return '<span class="verdict info">info</span>'
    return ('<span class="verdict pass">PASS</span>' if passed
            else '<span class="verdict fail">FAIL</span>')


def _number(value: float) -> str:
    if not math.isfinite(value):
        return "not measured"
    return f"{value:.4g}"


def _metric_row(m: Metric) -> str:
    e = html.escape
    bound = "" if m.bound is None else f"{e(m.bound.op)} {_number(m.bound.limit)}"
    source = "" if m.bound is None else e(m.bound.source)
    label = e(m.label or m.name)
    return (f"<tr><td>{label}<br><code>{e(m.name)}</code></td>"
            f'<td class="num">{_number(m.value)}</td><td>{e(m.unit)}</td>'
            f"<td>{bound}</td><td>{source}</td><td>{_verdict(m.passed)}</td></tr>")


def _png_data_uri(path: Path) -> str:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise PictureError(str(path), f"cannot read: {exc.strerror or exc}") from None
    if not data.startswith(PNG_SIGNATURE):
        raise PictureError(str(path), "not a PNG file")
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def render_report(metrics: Metrics, base_dir: str | Path) -> str:
    """The page (module docstring); pictures are read from `base_dir` (PictureError if one is
    missing or not a PNG)."""
    e = html.escape
    base = Path(base_dir)
    title = metrics.title or "Run report"
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f'<meta http-equiv="Content-Security-Policy" content="{CSP}">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{e(title)}</title><style>{_STYLE}</style></head><body>",
        f"<h1>{e(title)} {_verdict(metrics.passed)}</h1>",
        "<nav><ul>",
    ]
    for p in metrics.phases:
        parts.append(f'<li><a href="#phase-{e(p.name)}">{e(p.title or p.name)}</a> '
                     f"{_verdict(p.passed)}</li>")
    parts.append("</ul></nav>")
    for p in metrics.phases:
        parts.append(f'<section id="phase-{e(p.name)}"><h2>{e(p.title or p.name)} '
                     f"{_verdict(p.passed)}</h2>")
        if p.summary:
            parts.append(f"<p>{e(p.summary)}</p>")
        if p.metrics:
            parts.append("<table><thead><tr><th>metric</th><th>value</th><th>unit</th>"
                         "<th>bound</th><th>bound's source</th><th>result</th></tr></thead>"
                         "<tbody>")
            parts.extend(_metric_row(m) for m in p.metrics)
            parts.append("</tbody></table>")
        for image in p.images:
            uri = _png_data_uri(base / image.file)
            alt = e(image.caption or image.file)
            parts.append(f'<figure><img src="{uri}" alt="{alt}">'
                         f"<figcaption>{e(image.caption)}</figcaption></figure>")
        parts.append("</section>")
    parts.append("</body></html>\n")
    return "\n".join(parts)


def write_report(metrics_path: str | Path, out_path: str | Path | None = None) -> Path:
    """Read `metrics_path` and write its report (default: report.html beside it), atomically."""
    source = Path(metrics_path)
    out = Path(out_path) if out_path is not None else source.parent / "report.html"
    page = render_report(load_metrics(source), source.parent)
    write_text_atomic(out, page)
    return out
