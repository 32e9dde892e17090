"""Writing an audit: ``audit/findings.parquet`` (one row per finding, for later stages to mask
by), ``audit/report.json``, a readable ``audit/report.md`` with per-source tables, and one PNG
per source (gripper command against the measured gripper, command against state change)."""

from __future__ import annotations

from collections import Counter, defaultdict
from dataclasses import asdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import polars as pl  # noqa: E402

from ..dataset.shards import (
    atomic_write_bytes,
    atomic_write_json,
    episode_steps,
    write_table_atomic,
)
from .episode import SEVERITIES, EpisodeData, Finding, findings_table, paired_dims  # noqa: E402


def summarize(findings: list[Finding], episodes: pl.DataFrame) -> dict:
    by_source: dict[str, dict] = {}
    for source in sorted(set(episodes["source"])):
        mine = [f for f in findings if f.source == source]
        counts = Counter((f.check, f.severity) for f in mine)
        by_source[source] = {
            "episodes": int((episodes["source"] == source).sum()),
            "episodes_with_severe_findings": len(
                {f.parent_id for f in mine if f.severity == "severe" and f.parent_id}
            ),
            "source_level_severe_findings": sum(
                f.severity == "severe" and f.parent_id is None for f in mine
            ),
            "findings": {
                f"{check}/{severity}": n for (check, severity), n in sorted(counts.items())
            },
        }
    return {
        "sources": by_source,
        "severity_counts": dict(Counter(f.severity for f in findings)),
        "findings": [asdict(f) for f in findings],
    }


def _markdown(summary: dict, findings: list[Finding], plots: dict[str, str]) -> str:
    lines = ["# Audit report", ""]
    for source, info in summary["sources"].items():
        lines += [
            f"## {source}",
            "",
            f"{info['episodes']} episodes, {info['episodes_with_severe_findings']} with "
            f"severe findings; {info['source_level_severe_findings']} severe findings about "
            "the source as a whole (episode column empty).",
            "",
        ]
        groups: dict[tuple[str, str, str], list[Finding]] = defaultdict(list)
        for f in findings:
            if f.source == source:
                groups[(f.severity, f.check, f.field)].append(f)
        if groups:
            lines += ["| severity | check | field | episodes | example |", "|---|---|---|---|---|"]
            for (severity, check, field), items in sorted(
                groups.items(), key=lambda kv: (SEVERITIES.index(kv[0][0]), kv[0][1:])
            ):
                example = items[0].evidence.replace("|", "\\|")
                lines.append(f"| {severity} | {check} | {field} | {len(items)} | {example} |")
        else:
            lines.append("No findings.")
        if source in plots:
            lines += ["", f"![{source}]({plots[source]})"]
        lines.append("")
    return "\n".join(lines)


def _plot_source(source: str, examples: list[EpisodeData], path: Path) -> bool:
    """Gripper command vs measured gripper over time, and command vs state change."""
    figure, (left, right) = plt.subplots(1, 2, figsize=(10, 3.6))
    drew = False
    for ep in examples:
        command = ep.gripper_command()
        if command is not None and "gripper_state" in ep.steps.columns:
            seconds = (ep.column("timestamp_ns") - ep.column("timestamp_ns")[0]) / 1e9
            left.plot(seconds, command, label="command closedness")
            left.plot(seconds, ep.column("gripper_state"), label="measured closedness")
            left.set(title=f"gripper, {ep.parent_id.split(':')[1]}", xlabel="s")
            left.legend(fontsize=7)
            drew = True
            break
    for ep in examples:
        pairs = paired_dims(ep)
        if pairs:
            i, j, name = pairs[0]
            command, state = ep.matrix("command"), ep.matrix("state")
            right.scatter(np.diff(state[:, j]), command[:-1, i], s=4, alpha=0.5)
            right.set(
                title=f"command vs state change ({name})",
                xlabel="state[t+1] - state[t]",
                ylabel="command[t]",
            )
            drew = True
    if drew:
        figure.suptitle(source)
        figure.tight_layout()
        figure.savefig(path, dpi=80)
    plt.close(figure)
    return drew


def write_report(dataset: Path, findings: list[Finding], examples_per_source: int = 5) -> dict:
    """Write the audit files into ``dataset/audit/`` and return the summary."""
    out = dataset / "audit"
    episodes = pl.read_parquet(dataset / "*" / "episodes.parquet")
    summary = summarize(findings, episodes)
    write_table_atomic(out / "findings.parquet", findings_table(findings))
    rows = {r["parent_id"]: r for r in episodes.iter_rows(named=True)}
    examples: dict[str, list[EpisodeData]] = defaultdict(list)
    wanted = set(episodes["source"])
    for split in sorted(set(episodes["split"])):
        for parent, steps in episode_steps(dataset, split):
            row = rows[parent]
            if len(examples[row["source"]]) < examples_per_source:
                examples[row["source"]].append(EpisodeData.of(row, steps))
            if all(len(examples[s]) >= examples_per_source for s in wanted):
                break
    plots = {}
    for source, eps in examples.items():
        name = f"{source}.png"
        if _plot_source(source, eps, out / name):
            plots[source] = name
    atomic_write_json(out / "report.json", summary)
    atomic_write_bytes(out / "report.md", _markdown(summary, findings, plots).encode())
    return summary
