"""The match table (``matches.parquet``, :data:`MATCH_SCHEMA`): one row per
:class:`~.matcher.MatchRecord` (:func:`match_table`), and the counts a report gives of it
(:func:`match_summary`).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence

import numpy as np
import pyarrow as pa

from .fingerprint import FINGERPRINT
from .matcher import MatchRecord

MATCH_SCHEMA = pa.schema(
    [
        ("trajectory_id", pa.string(), False),
        ("data_source", pa.string()),
        ("task", pa.string()),
        ("source", pa.string()),  # the parent's source; else the source(s) searched
        ("source_mapping", pa.string(), False),  # mapped | unmapped_all_sources
        # exact | token_overlap | embedding | no_task | none | task_mismatch | mismatch
        ("task_match", pa.string(), False),
        ("candidates", pa.int32(), False),  # candidate parents after the source/task filter
        ("num_frames", pa.int32(), False),
        ("parent_id", pa.string()),  # best candidate, also when not accepted
        ("parent_split", pa.string()),
        ("view", pa.string()),
        ("crop", pa.float32()),  # parent crop x window scale that matched best (rough)
        ("confidence", pa.float32()),
        ("runner_up_parent_id", pa.string()),
        ("runner_up_confidence", pa.float32()),
        ("time_ratio", pa.float32()),  # parent seconds per trajectory second
        ("accepted", pa.bool_(), False),
        ("reason", pa.string(), False),  # one of REASONS
        ("mirrored", pa.bool_(), False),  # matched with the frames flipped left-right
        ("monotone", pa.bool_(), False),  # False: the alignment plays the parent backward
        ("duplicate_of", pa.string()),  # unmatched: its near-duplicate group's trajectory id
        ("frame_steps", pa.list_(pa.int32())),  # parent step of each frame; accepted only
        ("frame_confidence", pa.list_(pa.float32())),  # accepted only
        ("notes", pa.list_(pa.string()), False),
    ],
    metadata={"fierce.table": "parent_matches", "fierce.fingerprint": FINGERPRINT},
)


def match_table(records: Sequence[MatchRecord]) -> pa.Table:
    columns: dict[str, list] = {name: [] for name in MATCH_SCHEMA.names}
    for record in records:
        for name in MATCH_SCHEMA.names:
            value = getattr(record, name)
            if isinstance(value, np.ndarray):
                value = value.tolist()
            elif isinstance(value, tuple):
                value = list(value)
            columns[name].append(value)
    return pa.table(columns, schema=MATCH_SCHEMA)


def match_summary(table: pa.Table | Sequence[MatchRecord]) -> dict:
    """Counts for a report: trajectories, accepted, match rate, confidence quantiles (of the
    accepted and of all best candidates), reasons, task-match kinds, unmapped data sources."""
    if not isinstance(table, pa.Table):
        table = match_table(table)
    rows = table.select(
        ["data_source", "source_mapping", "task_match", "confidence", "accepted", "reason"]
    ).to_pylist()
    total = len(rows)
    accepted = [r for r in rows if r["accepted"]]

    def quantiles(values: list[float]) -> dict | None:
        if not values:
            return None
        q = np.quantile(np.asarray(values, np.float64), [0.0, 0.1, 0.5, 0.9, 1.0])
        return {
            k: round(float(v), 4)
            for k, v in zip(("min", "p10", "p50", "p90", "max"), q, strict=True)
        }

    by_source: dict[str, list[int]] = {}
    for r in rows:
        counts = by_source.setdefault(r["data_source"] or "", [0, 0])
        counts[0] += 1
        counts[1] += int(r["accepted"])
    return {
        "trajectories": total,
        "accepted": len(accepted),
        "match_rate": len(accepted) / total if total else 0.0,
        "confidence_accepted": quantiles([r["confidence"] for r in accepted]),
        "confidence_best_candidate": quantiles(
            [r["confidence"] for r in rows if r["confidence"] is not None]
        ),
        "reasons": dict(Counter(r["reason"] for r in rows).most_common()),
        "task_match": dict(Counter(r["task_match"] for r in rows).most_common()),
        "unmapped_data_sources": sorted(
            {r["data_source"] or "" for r in rows if r["source_mapping"] == "unmapped_all_sources"}
        ),
        "by_data_source": {
            k: {"trajectories": v[0], "accepted": v[1]} for k, v in sorted(by_source.items())
        },
    }
