"""The report's pages as HTML text: ``index.html`` and one page per example episode.

Plain HTML and one inline stylesheet, no script; every table has an ``id`` (``counts``,
``quarantine``, ``audit-severity``, ``audit-<source>``, ``findings-<source>``,
``mask-rates-<source>``, ``mask-reasons-<source>``) and the numbers are printed as
``fierce masks`` prints them (rates to three decimals). Every link is relative to the page.
"""

from __future__ import annotations

from html import escape

import polars as pl

from .. import __version__
from ..dataset.schema import SPLITS
from ..label.rules import LOSSES
from .columns import mask_state
from .report_data import Report, slug

STYLE = """
body { font: 14px/1.45 system-ui, sans-serif; margin: 24px auto; max-width: 1180px;
       color: #1d2330; background: #fbfbfd; padding: 0 16px; }
h1 { font-size: 22px; } h2 { margin-top: 32px; border-bottom: 2px solid #d7dbe6; }
table { border-collapse: collapse; margin: 8px 0 16px; background: white; }
th, td { border: 1px solid #d7dbe6; padding: 3px 8px; text-align: left; vertical-align: top; }
th { background: #eef1f7; } td.n { text-align: right; font-variant-numeric: tabular-nums; }
.severe { color: #b3261e; font-weight: 600; } .warning { color: #9a6700; }
.info { color: #53607a; } .muted { color: #6b7489; }
.strip img { height: 36px; margin-right: 2px; border: 1px solid #c9cedb; }
.frames img { height: 72px; margin-right: 4px; }
.frames figure { display: inline-block; margin: 0 6px 6px 0; font-size: 12px; }
.example { display: inline-block; margin: 0 10px 6px 0; }
code { background: #eef1f7; padding: 1px 4px; font-size: 12px; word-break: break-all; }
img.plot { max-width: 100%; border: 1px solid #d7dbe6; }
"""


def _page(title: str, body: list[str]) -> str:
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{escape(title)}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n"
        + "\n".join(body)
        + "\n</body>\n</html>\n"
    )


def _table(table_id: str, header: list[str], rows: list[list[str]], numeric=()) -> str:
    """A table whose cells are already HTML; columns named in ``numeric`` align right."""
    head = "".join(f"<th>{escape(h)}</th>" for h in header)
    lines = [f'<table id="{escape(table_id)}">', f"<tr>{head}</tr>"]
    for row in rows:
        cells = "".join(
            f'<td class="n">{c}</td>' if h in numeric else f"<td>{c}</td>"
            for h, c in zip(header, row, strict=True)
        )
        lines.append(f"<tr>{cells}</tr>")
    lines.append("</table>")
    return "\n".join(lines)


def _severity(severity: str) -> str:
    return f'<span class="{escape(severity)}">{escape(severity)}</span>'


def _examples(report: Report, parents: list[str], prefix: str = "") -> str:
    """Links to example episodes, each with a strip of three frames and its view command."""
    cells = []
    for parent in parents:
        example = report.examples.get(parent)
        if example is None:
            continue
        thumbs = example.thumbnails
        indices = sorted({0, len(thumbs) // 2, len(thumbs) - 1}) if thumbs else []
        picked = [thumbs[i] for i in indices]
        strip = "".join(
            f'<img src="{prefix}{escape(name)}" alt="step {step}">' for name, step, _ in picked
        )
        name = parent.split(":")[1] if parent.count(":") >= 3 else parent
        cells.append(
            f'<span class="example"><a href="{prefix}{escape(example.page)}">'
            f'<span class="strip">{strip}</span><br>{escape(name)}</a>'
            f"<details><summary>fierce view</summary><code>{escape(example.view_command)}"
            "</code></details></span>"
        )
    return "".join(cells)


# -- index.html ------------------------------------------------------------------------------


def index_page(report: Report) -> str:
    sources = report.sources
    body = [
        f"<h1>fierce report: {escape(str(report.directory))}</h1>",
        f'<p class="muted">dataset {escape(str(sources.dataset))}'
        + (f" · samples {escape(str(sources.samples))}" if sources.samples else "")
        + f" · run key {escape(str(sources.manifest.get('run_key', ''))[:12])}"
        + f" · fierce {escape(__version__)}</p>",
        '<p><a href="#counts">counts</a> · <a href="#quarantine">quarantine</a> · '
        '<a href="#audit">audit</a> · <a href="#masks">masks</a></p>',
    ]
    body += _counts_section(report) + _quarantine_section(report)
    body += _audit_section(report) + _masks_section(report)
    return _page(f"fierce report: {report.directory}", body)


def _counts_section(report: Report) -> list[str]:
    counts = report.counts
    header = [
        "split",
        "source",
        "episodes",
        "steps",
        "valid_steps",
        "successes",
        "failures",
        "unknown",
    ] + (["samples"] if "samples" in counts.columns else [])
    rows = [[escape(str(r[h])) for h in header] for r in counts.iter_rows(named=True)]
    return [
        '<h2 id="counts">Episodes per split and source</h2>',
        "<p>Outcomes: successes y = 1, failures y = 0, unknown y null (not verified or not "
        "attributable to the policy).</p>",
        _table("counts", header, rows, numeric=header[2:]),
    ]


def _quarantine_section(report: Report) -> list[str]:
    quarantine = report.quarantine
    out = ['<h2 id="quarantine">Quarantine</h2>']
    if quarantine.is_empty():
        return out + ["<p>Nothing was quarantined: every input restored.</p>"]
    header = ["input_path", "episode_key", "stage", "topic", "field", "reason"]
    rows = [
        [escape("" if r[h] is None else str(r[h])) for h in header]
        for r in quarantine.iter_rows(named=True)
    ]
    out.append(
        f"<p>{quarantine.height} records (<code>quarantine.parquet</code>); "
        "episode <code>*</code> is a record about the whole input.</p>"
    )
    return out + [_table("quarantine", header, rows)]


def _audit_section(report: Report) -> list[str]:
    out = ['<h2 id="audit">Audit</h2>']
    audit = report.audit
    if audit is None:
        return out + ["<p>Not audited: run <code>fierce audit DIR</code>.</p>"]
    severities = audit.get("severity_counts", {})
    out.append(
        _table(
            "audit-severity",
            ["severity", "findings"],
            [[_severity(s), str(severities.get(s, 0))] for s in ("severe", "warning", "info")],
            numeric=("findings",),
        )
    )
    groups = report.finding_groups
    for source, info in audit.get("sources", {}).items():
        out += [
            f'<h3 id="audit-source-{slug(source)}">{escape(source)}</h3>',
            f"<p>{info['episodes']} episodes, {info['episodes_with_severe_findings']} with "
            f"severe findings; {info['source_level_severe_findings']} severe findings about "
            "the source as a whole.</p>",
            _table(
                f"audit-{slug(source)}",
                ["check/severity", "findings"],
                [[escape(k), str(v)] for k, v in info["findings"].items()],
                numeric=("findings",),
            ),
        ]
        if source in report.plots:
            out.append(
                f'<p><img class="plot" src="{escape(report.plots[source])}" '
                f'alt="audit plots of {escape(source)}"></p>'
            )
        mine = groups.filter(pl.col("source") == source) if not groups.is_empty() else groups
        rows = [
            [
                _severity(g["severity"]),
                escape(g["check"]),
                escape(g["field"]),
                str(g["findings"]),
                str(g["episodes"]),
                escape(g["evidence"]),
                _examples(report, g["examples"]),
            ]
            for g in mine.iter_rows(named=True)
        ]
        header = [
            "severity",
            "check",
            "field",
            "findings",
            "episodes",
            "first evidence",
            "examples",
        ]
        out.append(
            _table(f"findings-{slug(source)}", header, rows, numeric=("findings", "episodes"))
        )
    return out


def _masks_section(report: Report) -> list[str]:
    out = ['<h2 id="masks">Masks</h2>']
    rates, reasons = report.mask_rates, report.reasons
    if rates is None:
        return out + [
            "<p>A dataset without samples: report a sample directory "
            "(<code>fierce label DIR --out SAMPLES</code>) to see masks.</p>"
        ]
    if rates.is_empty():
        return out + ["<p>No samples (every input was quarantined or empty).</p>"]
    splits = [s for s in SPLITS if s in set(reasons["split"]) | set(rates["split"])]
    examples = {
        (r["source"], r["loss"], r["reason"]): r["examples"]
        for r in report.reason_examples.iter_rows(named=True)
    }
    out.append(
        "<p>The share of samples each loss may supervise, and why a loss is masked "
        "(a sample masked for two reasons counts under each), as "
        "<code>fierce masks</code> prints them.</p>"
    )
    for source in rates["source"].unique().sort():
        mine = rates.filter(pl.col("source") == source)
        header = ["split", "kind", "samples", *LOSSES]
        rows = [
            [
                escape(r["split"]),
                escape(r["sample_kind"]),
                str(r["samples"]),
                *(f"{r[loss]:.3f}" for loss in LOSSES),
            ]
            for r in mine.iter_rows(named=True)
        ]
        out += [
            f'<h3 id="masks-source-{slug(source)}">{escape(source)}</h3>',
            _table(f"mask-rates-{slug(source)}", header, rows, numeric=header[2:]),
        ]
        why = reasons.filter(pl.col("source") == source).sort(
            pl.col("loss").replace_strict({loss: i for i, loss in enumerate(LOSSES)}), "reason"
        )
        rows = []
        for (loss, reason), group in why.group_by("loss", "reason", maintain_order=True):
            counts = dict(zip(group["split"], group["samples"], strict=True))
            rows.append(
                [escape(loss), escape(reason)]
                + [str(counts.get(split, "")) for split in splits]
                + [_examples(report, examples.get((source, loss, reason), []))]
            )
        header = ["loss", "reason", *splits, "examples"]
        out.append(_table(f"mask-reasons-{slug(source)}", header, rows, numeric=splits))
    return out


# -- one example episode ---------------------------------------------------------------------


def episode_page(report: Report, parent: str) -> str:
    example = report.examples[parent]
    episode, row = example.episode, example.episode.row
    facts = [
        ["split", row["split"]],
        ["source", row["source"]],
        ["task", row["task"] or ""],
        ["steps", f"{row['num_steps']} ({row['num_valid_steps']} valid)"],
        ["termination", row["termination"]],
        ["outcome", "unknown" if row["outcome"] is None else str(row["outcome"])],
        ["verified", str(row["outcome_verified"])],
        ["policy", f"{row['policy_id']} round {row['collection_round']}"],
        ["log", row["source_path"]],
    ]
    frames = "".join(
        f'<figure><img src="../{escape(name)}" alt="step {step}">'
        f"<figcaption>step {step}, {seconds:.2f} s</figcaption></figure>"
        for name, step, seconds in example.thumbnails
    )
    body = [
        '<p><a href="../index.html">← report</a></p>',
        f"<h1>{escape(parent)}</h1>",
        _table("episode", ["", "value"], [[escape(k), escape(str(v))] for k, v in facts]),
        f'<div class="frames">{frames or "no camera logged"}</div>',
        "<p>Its recording (the <code>[view]</code> extra), then <code>rerun FILE.rrd</code> "
        "to open it, or <code>--spawn</code> instead of <code>--out</code>:</p>",
        f"<p><code>{escape(example.view_command)}</code></p>",
        "<h2>Audit findings</h2>",
    ]
    if episode.findings:
        rows = [
            [
                _severity(f["severity"]),
                escape(f["check"]),
                escape(f["field"]),
                escape(_span(f, episode.start_ns)),
                escape(f["evidence"]),
            ]
            for f in episode.findings
        ]
        body.append(
            _table("episode-findings", ["severity", "check", "field", "time", "evidence"], rows)
        )
    else:
        body.append("<p>None.</p>")
    body += ["<h2>Masks</h2>", _episode_masks(episode)]
    return _page(parent, body)


def _span(finding: dict, start_ns: int) -> str:
    if finding["first_ns"] is None:
        return "whole episode"
    first, last = (finding[k] - start_ns for k in ("first_ns", "last_ns"))
    return f"{first / 1e9:.2f} – {last / 1e9:.2f} s"


def _episode_masks(episode) -> str:
    samples = episode.samples
    if samples is None or samples.is_empty():
        return "<p>No samples: report a sample directory to see them.</p>"
    rows = []
    for (kind, view), group in samples.group_by("sample_kind", "view", maintain_order=True):
        cells = []
        for loss in LOSSES:
            states = group.select(
                pl.struct(f"mask_{loss}", f"reason_{loss}").map_elements(
                    lambda s, loss=loss: mask_state(s[f"mask_{loss}"], s[f"reason_{loss}"]),
                    return_dtype=pl.String,
                )
            ).to_series()
            tally = states.value_counts(sort=True)
            cells.append("<br>".join(f"{escape(s)} ×{n}" for s, n in tally.iter_rows()))
        rows.append([escape(kind), escape(view), str(group.height), *cells])
    return _table("episode-masks", ["kind", "view", "samples", *LOSSES], rows, numeric=("samples",))
