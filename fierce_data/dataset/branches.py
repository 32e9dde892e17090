"""Same-state branches: read branch tables and link each row to its parent state.

A branch row names its parent state by log name and stamp. Linking finds the restored episode
of that log whose time range holds the stamp and the step as of that stamp (the latest step at
or before it), so the branch inherits the parent's id and split. A row that cannot be linked
is kept with ``link_error`` saying why, never dropped.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..errors import FierceError
from ..ingest.ros_streams import log_name
from .schema import BRANCH_SCHEMA, LINKED_BRANCH_SCHEMA
from .shards import read_ipc


class BranchError(FierceError, ValueError):
    """A branch file that does not hold a branch table."""


def read_branches(paths: list[Path]) -> pa.Table:
    """Concatenate branch tables, checking every required column (the error names the file)."""
    tables = []
    for path in paths:
        try:
            table = pq.read_table(path)
        except (OSError, pa.ArrowInvalid) as err:
            raise BranchError(f"{path}: not a readable Parquet file: {err}") from None
        missing = [f.name for f in BRANCH_SCHEMA if f.name not in table.column_names]
        if missing:
            raise BranchError(f"{path}: branch table lacks columns {missing}")
        try:
            tables.append(table.select(BRANCH_SCHEMA.names).cast(BRANCH_SCHEMA))
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as err:
            raise BranchError(f"{path}: branch columns have the wrong types: {err}") from None
    if not tables:
        return BRANCH_SCHEMA.empty_table()
    return pa.concat_tables(tables).sort_by(
        [("branch_set", "ascending"), ("candidate", "ascending")]
    )


def link_branches(branches: pa.Table, episodes: list[dict]) -> pa.Table:
    """Add parent_id, split, step, step_offset_ns and link_error to every branch row.
    ``episodes`` are the written episodes (``row`` and ``steps_file``)."""
    by_log: dict[str, list[dict]] = {}
    for episode in episodes:
        by_log.setdefault(log_name(Path(episode["row"]["source_path"])), []).append(episode)
    step_times: dict[str, np.ndarray] = {}
    links = []
    for row in branches.select(["log", "state_stamp_ns"]).to_pylist():
        stamp = row["state_stamp_ns"]
        holders = [
            e
            for e in by_log.get(row["log"], [])
            if e["row"]["start_ns"] <= stamp <= e["row"]["end_ns"]
        ]
        if len(holders) != 1:
            reason = (
                f"no restored episode of log {row['log']!r} holds {stamp} ns"
                if not holders
                else f"{len(holders)} episodes of {row['log']!r} hold it"
            )
            links.append((None, None, None, None, reason))
            continue
        episode = holders[0]
        parent = episode["row"]["parent_id"]
        if parent not in step_times:
            step_times[parent] = (
                read_ipc(Path(episode["steps_file"])).column("timestamp_ns").to_numpy()
            )
        times = step_times[parent]
        step = int(np.searchsorted(times, stamp, side="right")) - 1
        if step < 0:
            links.append((None, None, None, None, f"{stamp} ns is before the first step"))
            continue
        links.append((parent, episode["row"]["split"], step, stamp - int(times[step]), None))
    columns = list(zip(*links, strict=True)) if links else [[]] * 5
    extra = {
        name: pa.array(values, LINKED_BRANCH_SCHEMA.field(name).type)
        for name, values in zip(
            LINKED_BRANCH_SCHEMA.names[len(BRANCH_SCHEMA) :], columns, strict=True
        )
    }
    return pa.table(
        {**{n: branches.column(n) for n in BRANCH_SCHEMA.names}, **extra},
        schema=LINKED_BRANCH_SCHEMA,
    )
