"""``report.html``: one self-contained page per job (``cycle``, ``run``, ``corroborate``,
``sweep``) to hand to a colleague or take to a design review.

The page is built from what the job wrote into its folder (the manifest's files) plus the
job's summary, so it never shows a figure the folder does not hold:

- the case, the job, its status and stop reason;
- the key figures (every number of the summary, with the unit in its name);
- the warnings (stop reason, plausibility and geometry warnings, failed cases or samples);
- the wear rates of every law, with the ratio to the measured rate when the case has one;
- the comparison with measured data (``comparison.csv``, ``corroboration.csv``,
  ``laws.csv``) and every other table (``history.csv``, ``sweep.csv``, ...) in full; the
  per-step ``cycle_NNN.csv`` of the last stage folded;
- every plot (PNG embedded as base64 ``data:`` URIs);
- the inputs as validated (``case.toml`` of the folder, every default filled in);
- the SHA-256 of the inputs' contents (case file and every file the case names, the same
  hashes as the run's resume identity, :func:`adaptive_wear.run.run_identity`) and of every
  output file, so a reader can check that the files in hand are the ones described;
- the software versions (``versions.json``).

Self-contained: no script, no external stylesheet, font or image; a Content-Security-Policy
``<meta>`` forbids every network request (``default-src 'none'``), so a browser that opened
the page offline or online shows the same. Written atomically, listed in the manifest.

Tables show numbers rounded to 6 significant digits; the CSV files hold every digit.
"""

from __future__ import annotations

import base64
import csv
import datetime as _dt
import hashlib
import html
import json
import math
import os
import weakref
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from adaptive_wear.writers.atomic import write_text_atomic

__all__ = ["REPORT_NAME", "CSP", "write_report", "report_html", "input_hashes"]

REPORT_NAME = "report.html"
#: no network, no script: images only from data: URIs, styles only inline
CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'; script-src 'none'"
_SUMMARY_FILES = {
    "cycle": "summary.json",
    "run": "summary.json",
    "corroborate": "corroboration.json",
    "sweep": "sweep_summary.json",
}
#: tables that compare with measured data, shown first and under that heading
_COMPARISON_TABLES = ("comparison.csv", "corroboration.csv", "laws.csv", "holdout.csv")
#: files whose content changes after the report is written (never hashed)
_UNHASHED = {REPORT_NAME, "manifest.json", "job.lock"}
_MAX_TABLE_ROWS = 2000  # beyond this a table is cut (the CSV holds it all)
_STYLE = """
body { font-family: sans-serif; margin: 2em auto; max-width: 75em; color: #222;
       line-height: 1.35; padding: 0 1em; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; } h2 { border-bottom: 1px solid #bbb;
     margin-top: 1.8em; font-size: 1.25em; }
table { border-collapse: collapse; margin: 0.5em 0 1em 0; font-size: 0.85em; }
th, td { border: 1px solid #ccc; padding: 0.15em 0.5em; text-align: right; }
th { background: #eef; } td.k, th.k { text-align: left; font-family: monospace; }
.scroll { overflow-x: auto; max-width: 100%; }
pre { background: #f6f6f6; padding: 0.6em; overflow-x: auto; font-size: 0.85em; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.85em; color: #555; }
.warn { background: #fff4e0; border-left: 4px solid #e69500; padding: 0.3em 0.8em; }
.ok { color: #2a7a2a; } .muted { color: #666; font-size: 0.85em; }
"""


# ---------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------
def _esc(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _num(v: Any) -> str:
    """A value for a table cell: numbers to 6 significant digits, None as an empty cell."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return f"{v:.6g}"
    return str(v)


def _cell(text: str) -> str:
    """A CSV cell as read: numbers re-formatted, text escaped. A text ``float`` accepts
    holds none of the characters HTML escapes (& < > " '), nor does a formatted float, so
    numbers skip the escaping (a case's report shows its cycle table, about 5,700 cells,
    issue 15)."""
    try:
        f = float(text)
    except ValueError:
        return _esc(text)
    if text.strip().lstrip("+-").isdigit():
        return text
    return "nan" if math.isnan(f) else f"{f:.6g}"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _flatten(d: Mapping, prefix: str = "") -> Iterable[tuple[str, Any]]:
    for k, v in d.items():
        dotted = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, Mapping):
            yield from _flatten(v, dotted)
        else:
            yield dotted, v


def _kv_table(items: Iterable[tuple[str, Any]], head=("name", "value")) -> str:
    rows = "".join(f'<tr><td class="k">{_esc(k)}</td><td>{_esc(_num(v))}</td></tr>'
                   for k, v in items)  # fmt: skip
    top = (
        f'<tr><th class="k">{_esc(head[0])}</th><th>{_esc(head[1])}</th></tr>' if any(head) else ""
    )
    return f"<table>{top}{rows}</table>"


def _csv_table(path: Path) -> str:
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        return '<p class="muted">(empty)</p>'
    head, body = rows[0], rows[1:]
    cut = len(body) > _MAX_TABLE_ROWS
    body = body[:_MAX_TABLE_ROWS]
    out = ["<div class=scroll><table><tr>"]
    out += [f"<th>{_esc(h)}</th>" for h in head]
    out.append("</tr>")
    for r in body:
        out.append("<tr>" + "".join(f"<td>{_cell(c)}</td>" for c in r) + "</tr>")
    out.append("</table></div>")
    if cut:
        out.append(f'<p class="muted">first {_MAX_TABLE_ROWS} rows; {path.name} holds all</p>')
    return "".join(out)


def input_hashes(case=None, *, identity: Mapping | None = None, inputs=()) -> list[dict]:
    """SHA-256 of every input file's content: the case file, every file the case names
    (as in the run's resume identity: ``{"path", "sha256"}`` values), and ``inputs``.

    Returns ``[{"key", "path", "sha256"}]`` (sha256 None for a file that does not exist).
    """
    out: list[dict] = []
    seen: set[str] = set()

    def add(key: str, path) -> None:
        p = Path(path)
        if str(p) in seen:
            return
        seen.add(str(p))
        out.append({"key": key, "path": str(p), "sha256": _sha256(p) if p.is_file() else None})

    if case is not None and getattr(case, "path", None) is not None:
        add("case file", case.path)
    if identity is not None:
        for key, v in identity.items():
            if isinstance(v, Mapping) and "sha256" in v and "path" in v:
                if str(v["path"]) not in seen:
                    seen.add(str(v["path"]))
                    out.append({"key": key, "path": str(v["path"]), "sha256": v["sha256"]})
    elif case is not None:
        for key, v in _flatten(case.data):
            if isinstance(v, Path):
                add(key, v)
    for p in inputs:
        add("case file", p)
    return out


def _warnings(summary: Mapping, extra: Iterable[str]) -> list[str]:
    out: list[str] = []
    if summary.get("stop_reason"):
        out.append(f"stopped: {summary['stop_reason']}")
    if summary.get("complete") is False and not summary.get("stop_reason"):
        out.append("the run is not complete (interrupted); the tables stop at its last stage")

    def walk(d):
        if isinstance(d, Mapping):
            for k, v in d.items():
                if k == "warnings" and isinstance(v, list):
                    out.extend(str(w) for w in v)
                else:
                    walk(v)
        elif isinstance(d, list):
            for x in d:
                walk(x)

    walk(summary)
    for c in summary.get("cases", []) or []:  # corroborate
        if isinstance(c, Mapping) and c.get("status") not in (None, "ok"):
            out.append(f"case {c.get('case')}: {c.get('status')}")
    if summary.get("failed"):  # sweep
        out.append(f"{summary['failed']} sample(s) failed")
        for e in summary.get("first_errors", []) or []:
            out.append(f"sample {e.get('sample')}: {e.get('error')}")
    out.extend(extra)
    return list(dict.fromkeys(out))


def _rates_section(summary: Mapping, case) -> str:
    rates = summary.get("wear_rates")
    if not isinstance(rates, Mapping) or not rates:
        return ""
    measured = None
    if case is not None:
        try:
            from adaptive_wear.run import measured_rate

            measured = measured_rate(case)[0]
        except (KeyError, TypeError):
            measured = None
    chosen = summary.get("law")
    head = ["law", "volume mm^3/Mc", "mass mg/Mc", "max depth mm/Mc"]
    if measured is not None:
        head.append("predicted / measured")
    out = ["<h2 id=rates>Wear rates of every law</h2>"]
    what = "first stage (unworn geometry)" if summary.get("job") == "run" else "this cycle"
    out.append(f"<p>Rates at the {what}; the law of this job is <b>{_esc(chosen)}</b>.")
    if measured is not None:
        out.append(f" Measured rate of the case: {_num(measured)} mm^3/Mc.")
    out.append("</p><table><tr>" + "".join(f"<th>{_esc(h)}</th>" for h in head) + "</tr>")
    for name, r in rates.items():
        if not isinstance(r, Mapping):
            continue
        cells = [
            f'<td class="k">{"<b>" + _esc(name) + "</b>" if name == chosen else _esc(name)}</td>',
            f"<td>{_num(r.get('volume_mm3_per_Mc'))}</td>",
            f"<td>{_num(r.get('mass_mg_per_Mc'))}</td>",
            f"<td>{_num(r.get('max_depth_mm_per_Mc'))}</td>",
        ]
        if measured is not None:
            v = r.get("volume_mm3_per_Mc")
            cells.append(f"<td>{_num(v / measured) if v is not None and measured else ''}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</table>")
    return "".join(out)


def _listed_files(folder: Path) -> list[str]:
    from adaptive_wear.outdir import _RESULT_NAMES, read_manifest

    m = read_manifest(folder)
    if m is not None:
        # a job's result files written outside the atomic writers (the sweep's journal,
        # appended to) are not in the manifest: they are results all the same
        listed = [*m["files"], *(n for n in _RESULT_NAMES if n not in m["files"])]
        names = [n for n in listed if (folder / n).is_file()]
    else:  # a folder without a manifest: the job's own kinds of files only
        names = sorted(p.name for p in folder.iterdir() if p.suffix in (".csv", ".png", ".json"))
    return [n for n in names if n != REPORT_NAME]


def _png_figure(path: Path) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (
        f'<figure><img src="data:image/png;base64,{data}" alt="{_esc(path.name)}">'
        f"<figcaption>{_esc(path.name)}</figcaption></figure>"
    )


def _svg_figure(path: Path) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (
        f'<figure><img src="data:image/svg+xml;base64,{data}" alt="{_esc(path.name)}">'
        f"<figcaption>{_esc(path.name)}</figcaption></figure>"
    )


#: geometry_warnings of the geometries this process reported on, by identity: the cases
#: of a corroborate study (and the samples of a sweep) share a few geometries, and the
#: neutral seating behind the warnings casts rays at the femur (0.05-0.1 s a case; issue 15).
#: A Geometry is frozen and compares by identity; entries go with their geometry.
_GEOMETRY_WARNINGS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _geometry_warnings(geometry) -> list[str]:
    hit = _GEOMETRY_WARNINGS.get(geometry)
    if hit is None:
        from adaptive_wear.geometry import geometry_warnings

        hit = _GEOMETRY_WARNINGS[geometry] = tuple(geometry_warnings(geometry))
    return list(hit)


# ---------------------------------------------------------------------------------------
# the page
# ---------------------------------------------------------------------------------------
def report_html(
    folder: str | os.PathLike,
    *,
    job: str,
    summary: Mapping | None = None,
    case=None,
    identity: Mapping | None = None,
    inputs: Iterable[str | os.PathLike] = (),
    warnings: Iterable[str] = (),
    geometry=None,
) -> str:
    """The text of ``report.html`` for the job folder ``folder`` (see the module docstring).

    job : ``cycle``, ``run``, ``corroborate`` or ``sweep``
    summary : the job's summary (default: read from its summary file in the folder)
    case : the validated case (cycle, run, sweep); None for corroborate
    identity : the run's resume identity (its file hashes are reused), run only
    inputs : further input files to hash (the cases of a corroboration)
    warnings : further warning lines
    geometry : the job's :class:`adaptive_wear.geometry.Geometry`; its warnings (the lines
        ``check`` prints) are added
    """
    folder = Path(folder)
    if job not in _SUMMARY_FILES:
        raise ValueError(f"unknown job {job!r} (allowed: {', '.join(_SUMMARY_FILES)})")
    if summary is None:
        p = folder / _SUMMARY_FILES[job]
        summary = json.loads(p.read_text(encoding="utf-8")) if p.is_file() else {}
    files = _listed_files(folder)
    name = summary.get("case") or (case.name if case is not None else None)
    if job == "corroborate":
        name = f"{len(summary.get('cases', []))} cases"
    title = f"adaptive-wear {job}: {name}" if name else f"adaptive-wear {job}"
    now = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds").replace("+00:00", "Z")

    parts: list[str] = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f'<meta http-equiv="Content-Security-Policy" content="{CSP}">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{_esc(title)}</title><style>{_STYLE}</style></head><body>",
        f"<h1>{_esc(title)}</h1>",
    ]
    # --- the study --------------------------------------------------------------------
    from adaptive_wear.outdir import read_manifest

    manifest = read_manifest(folder) or {}
    meta = [
        ("job", job),
        ("case", name),
        ("case file", summary.get("case_file") or (case.path if case is not None else None)),
        ("law", summary.get("law")),
        ("output folder", str(folder.resolve())),
        ("started", manifest.get("started")),
        ("report written", now),
    ]
    if "complete" in summary:
        meta.append(("complete", summary["complete"]))
    parts.append(_kv_table([(k, v) for k, v in meta if v is not None], head=("", "")))
    description = summary.get("description") or (
        case.section("case").get("description") if case is not None else None
    )
    if description:
        parts.append(f"<p>{_esc(description)}</p>")
    parts.append(
        '<p class="muted">Contents: <a href="#figures">key figures</a> · '
        '<a href="#warnings">warnings</a> · <a href="#rates">wear rates</a> · '
        '<a href="#comparison">comparison with measured data</a> · '
        '<a href="#tables">tables</a> · <a href="#plots">plots</a> · '
        '<a href="#inputs">inputs as validated</a> · <a href="#hashes">content hashes</a> · '
        '<a href="#software">software</a></p>'
    )
    # --- key figures ------------------------------------------------------------------
    skip = ("software", "wear_rates", "description", "case_file", "cases", "laws",
            "influence", "holdout", "first_errors", "rows")  # fmt: skip
    figures = [
        (k, v)
        for k, v in _flatten({k: v for k, v in summary.items() if k not in skip})
        if not isinstance(v, list | tuple) and not k.endswith("warnings")
    ]
    parts.append("<h2 id=figures>Key figures</h2>")
    parts.append(
        '<p class="muted">Every number of the job\'s summary '
        f"({_esc(_SUMMARY_FILES[job])}); units are in the names (mm, mm^3, mg, MPa, N, s, "
        "per Mc = per million cycles).</p>"
    )
    parts.append(_kv_table(figures) if figures else '<p class="muted">(none)</p>')
    # --- warnings ---------------------------------------------------------------------
    extra = list(warnings)
    if geometry is not None:
        extra = [f"geometry: {w}" for w in _geometry_warnings(geometry)] + extra
    lines = _warnings(summary, extra)
    parts.append("<h2 id=warnings>Warnings</h2>")
    if lines:
        parts.append("".join(f'<p class="warn">{_esc(w)}</p>' for w in lines))
    else:
        parts.append('<p class="ok">No warnings.</p>')
    # --- rates ------------------------------------------------------------------------
    rates = _rates_section(summary, case)
    parts.append(rates or '<h2 id=rates>Wear rates of every law</h2><p class="muted">'
                 "This job computes no single set of rates (see the tables).</p>")  # fmt: skip
    # --- comparison -------------------------------------------------------------------
    parts.append("<h2 id=comparison>Comparison with measured data</h2>")
    compared = [n for n in _COMPARISON_TABLES if n in files]
    for n in compared:
        parts.append(f"<h3>{_esc(n)}</h3>{_csv_table(folder / n)}")
    if not compared:
        parts.append(
            '<p class="muted">No measured long-term data in this job'
            + (" (the case has no [experiment] curve or rate)" if job in ("run", "cycle") else "")
            + "; the rates table above gives the ratio to a measured rate when the case "
            "has one.</p>"
        )
    # --- other tables -----------------------------------------------------------------
    parts.append("<h2 id=tables>Tables</h2>")
    csvs = [n for n in files if n.endswith(".csv") and n not in compared]
    steps = sorted(n for n in csvs if n.startswith("cycle_"))
    for n in (n for n in csvs if not n.startswith("cycle_")):
        parts.append(f"<h3>{_esc(n)}</h3>{_csv_table(folder / n)}")
    if steps:
        last = steps[-1]
        parts.append(
            f"<details><summary>{_esc(last)}: every step of the last stage's cycle "
            f"({len(steps)} such file(s) in the folder)</summary>{_csv_table(folder / last)}"
            "</details>"
        )
    if not csvs:
        parts.append('<p class="muted">(none)</p>')
    # --- plots ------------------------------------------------------------------------
    parts.append("<h2 id=plots>Plots</h2>")
    images = [n for n in files if n.endswith((".png", ".svg"))]
    for n in images:
        parts.append(_png_figure(folder / n) if n.endswith(".png") else _svg_figure(folder / n))
    if not images:
        parts.append('<p class="muted">No plots (output.plots = false?).</p>')
    if "open_in_paraview.py" in files:
        parts.append(
            "<p>3D: <code>paraview --script=open_in_paraview.py</code> in this folder opens "
            "<code>wear.pvd</code> coloured by wear depth; every stage is also "
            "<code>stage_NNN.vtu</code> for meshio.</p>"
        )
    # --- inputs -----------------------------------------------------------------------
    parts.append("<h2 id=inputs>Inputs as validated</h2>")
    toml = folder / "case.toml"
    if toml.is_file():
        parts.append(
            '<p class="muted">case.toml of this folder: the case as the job ran it, '
            "validated, every default filled in.</p>"
            f"<pre>{_esc(toml.read_text(encoding='utf-8'))}</pre>"
        )
    elif job == "corroborate":
        parts.append(
            '<p class="muted">Each case of the study is validated and run in its own '
            "sub-folder, with its own case.toml and report.html; the cases and their "
            "content hashes are listed below.</p>"
        )
    # --- hashes -----------------------------------------------------------------------
    parts.append("<h2 id=hashes>Content hashes (SHA-256)</h2>")
    hashes = input_hashes(case, identity=identity, inputs=inputs)
    parts.append("<h3>Inputs</h3>")
    if hashes:
        parts.append(
            "<div class=scroll><table><tr><th class=k>key</th><th class=k>file</th>"
            "<th class=k>sha256</th></tr>"
            + "".join(
                f'<tr><td class="k">{_esc(h["key"])}</td><td class="k">{_esc(h["path"])}</td>'
                f'<td class="k">{_esc(h["sha256"] or "missing")}</td></tr>'
                for h in hashes
            )
            + "</table></div>"
        )
    else:
        parts.append('<p class="muted">(no input files)</p>')
    parts.append(
        "<h3>Outputs</h3><p class=muted>Check a file with <code>sha256sum FILE</code>. "
        "The manifest and this page are not listed (they change as the job ends).</p>"
    )
    hashed = [n for n in files if n not in _UNHASHED]
    parts.append(
        "<div class=scroll><table><tr><th class=k>file</th><th>bytes</th>"
        "<th class=k>sha256</th></tr>"
        + "".join(
            f'<tr><td class="k">{_esc(n)}</td><td>{(folder / n).stat().st_size}</td>'
            f'<td class="k">{_sha256(folder / n)}</td></tr>'
            for n in hashed
        )
        + "</table></div>"
    )
    # --- software ---------------------------------------------------------------------
    parts.append("<h2 id=software>Software</h2>")
    versions = None
    vfile = folder / "versions.json"
    if vfile.is_file():
        versions = json.loads(vfile.read_text(encoding="utf-8"))
    elif isinstance(summary.get("software"), Mapping):
        versions = summary["software"]
    if versions is None:
        from adaptive_wear.outdir import software_versions

        versions = software_versions()
    parts.append(_kv_table(versions.items(), head=("package", "version")))
    parts.append("</body></html>\n")
    return "\n".join(parts)


def write_report(folder: str | os.PathLike, *, job: str, **kwargs) -> Path:
    """Write ``report.html`` into ``folder`` atomically (listed in the job's manifest by the
    atomic writer's observer); keywords as :func:`report_html`. Returns its path."""
    folder = Path(folder)
    return write_text_atomic(folder / REPORT_NAME, report_html(folder, job=job, **kwargs))
