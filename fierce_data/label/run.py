"""``fierce label``: restored episodes (and matched action-free videos) -> a sample directory.

The driver of the label stage: it plans the preference pairs (:mod:`.pairs`), cuts every
trajectory's samples (:class:`.samples.SampleBuilder`) in work items, here or on an engine,
and writes them in order, so the shards are the same bytes on any engine.

Layout of a sample directory::

    manifest.json                 written last: label config, dataset it was built from, counts
    <split>/samples-NNNNN.parquet
    preferences.parquet
    matches.parquet               with a corpus: every match decision (fierce_data.match)
"""

from __future__ import annotations

import shutil
import uuid
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .. import __version__
from ..dataset.output import OutputFiles, check_target, exclusive
from ..dataset.schema import SPLITS
from ..dataset.shards import (
    MANIFEST,
    ShardInfo,
    ShardWriter,
    StepBlock,
    atomic_write_json,
    step_blocks,
    table_info,
    write_table_atomic,
)
from ..dataset.verify import mark_verified, read_manifest
from ..engine import Engine, LocalEngine, Needing, map_ordered
from ..match.table import match_table
from .pairs import plan_pairs
from .ranking import ranking_pairs
from .rules import AuditMasks, LabelConfig, reference_policies
from .samples import SampleBuilder
from .schema import PREFERENCE_SCHEMA, SAMPLE_SCHEMA, SAMPLE_SCHEMA_VERSION
from .trajectories import TrajectoryInfo, episode_trajectories, episode_views

Progress = Callable[[str, int, int], None]
MATCHES = "matches.parquet"  # the parent-match record of a labelled corpus

if TYPE_CHECKING:
    from .corpus import MatchedCorpus


def _ranking_index(dataset: Path, confidence: float) -> tuple[dict, list[dict]]:
    """(parent_id, step) -> clearly ordered pairs with both chunks, from branches.parquet."""
    path = dataset / "branches.parquet"
    if not path.exists():
        return {}, []
    branches = pq.read_table(path)
    pairs, skipped = ranking_pairs(branches, confidence)
    chunks = {(r["branch_set"], r["candidate"]): r["chunk"] for r in branches.to_pylist()}
    index: dict[tuple[str, int], list[dict]] = defaultdict(list)
    for pair in pairs.to_pylist():
        pair["chunk_plus"] = chunks[(pair["branch_set"], pair["preferred"])]
        pair["chunk_minus"] = chunks[(pair["branch_set"], pair["other"])]
        index[(pair["parent_id"], pair["step"])].append(pair)
    return dict(index), skipped


@dataclass
class LabelReport:
    out: str
    samples: dict[str, int]  # per split
    preference_pairs: int
    pairs_by_kind: dict[str, int]
    skipped_pairs: dict[str, int]
    ranking_sets_skipped: list[dict]
    reference_policy: dict[str, list]


def read_episodes(dataset: Path) -> dict[str, dict]:
    found = {}
    for split in SPLITS:
        path = dataset / split / "episodes.parquet"
        if path.exists():
            for row in pq.read_table(path).to_pylist():
                found[row["parent_id"]] = row
    return found


def label_dataset(
    dataset: Path,
    out: Path,
    config: LabelConfig | None = None,
    corpus: MatchedCorpus | None = None,
    progress: Progress | None = None,
    engine: Engine | None = None,
    parents_per_item: int = 8,
) -> LabelReport:
    """Write the sample shards of a restored (and audited) dataset. ``corpus`` adds the
    action-free videos of a matched corpus (:func:`fierce_data.label.corpus.match_for_labels`):
    a matched video is labelled right after its parent, with the parent's steps. Work items
    are blocks of ``parents_per_item`` parents (with their videos), cut in this process or on
    ``engine``; their tables are written in order, so the shards are the same bytes on any
    engine. One run at a time writes into ``out``
    (:func:`fierce_data.dataset.output.exclusive`), and never into a directory that holds
    something else (a dataset, someone's files)."""
    check_target(out, "samples")
    with exclusive(out):
        return _write_samples(
            dataset, out, config or LabelConfig(), corpus, progress, engine, parents_per_item
        )


@dataclass(frozen=True)
class _LabelItem:
    """One work item of the label stage: a block of a split's parents with their matched
    corpus videos, or a few corpus videos without a parent."""

    builder: SampleBuilder
    block: StepBlock | None
    episodes: dict[str, dict]
    attached: dict[str, list]  # parent id -> its matched videos, labelled right after it
    lone: tuple = ()  # unmatched videos
    spool: str | None = None  # a directory: the tables come back as an Arrow IPC file there
    # (local worker processes only: a Ray task may run on a node without this disk)


def _label_item(item: _LabelItem) -> tuple[list[pa.Table] | tuple[str, list[int]], int]:
    """The sample tables of one work item, one per trajectory in order, and how many
    trajectories it labelled. With ``item.spool`` (a worker process) the tables are written to
    an Arrow IPC file there and (its path, their row counts) come back instead: measured on a
    400-execution corpus, unpickling the returned tables was half the driver's time, where
    memory-mapping the file costs next to nothing."""
    tables, seen = _label_tables(item)
    if item.spool is None:
        return tables, seen
    path = Path(item.spool) / f"{uuid.uuid4().hex}.arrow"
    with pa.OSFile(str(path), "wb") as sink, pa.ipc.new_file(sink, SAMPLE_SCHEMA) as writer:
        for table in tables:
            writer.write_table(table)
    return (str(path), [t.num_rows for t in tables]), seen


def _unspooled(result: list[pa.Table] | tuple[str, list[int]]) -> list[pa.Table]:
    """The tables of :func:`_label_item`'s result (views of the spooled file, memory-mapped)."""
    if isinstance(result, list):
        return result
    path, rows = result
    merged = pa.ipc.open_file(pa.memory_map(path)).read_all()
    starts = np.cumsum([0, *rows]).tolist()
    return [merged.slice(a, b - a) for a, b in pairwise(starts)]


def _label_tables(item: _LabelItem) -> tuple[list[pa.Table], int]:
    tables, seen = [], 0

    def trajectories():
        if item.block is not None:
            for parent_id, steps in item.block.episodes():
                steps = steps.sort("step")
                yield from episode_trajectories(item.episodes[parent_id], item.block.split, steps)
                for video in item.attached.get(parent_id, ()):
                    yield video.load(item.episodes[parent_id], steps)
        for video in item.lone:
            yield video.load()

    last = None
    for traj in trajectories():
        rows = item.builder.samples(traj)
        if rows:
            tables.append(pa.Table.from_pylist(rows, schema=SAMPLE_SCHEMA))
        if traj.trajectory_id != last:
            last, seen = traj.trajectory_id, seen + 1
    return tables, seen


def _write_samples(
    dataset: Path,
    out: Path,
    config: LabelConfig,
    corpus: MatchedCorpus | None,
    progress: Progress | None,
    engine: Engine | None,
    parents_per_item: int,
) -> LabelReport:
    dataset_manifest = read_manifest(dataset)
    episodes = read_episodes(dataset)
    reference = reference_policies(list(episodes.values()), config.reference_policy)
    ranking, ranking_skipped = _ranking_index(dataset, config.ranking_confidence)
    infos = [
        TrajectoryInfo(
            ep["parent_id"],
            ep["parent_id"],
            ep["split"],
            ep["source"],
            ep["task"],
            episode_views(ep),
            {1: "successful", 0: "failure"}.get(ep["outcome"]),
        )
        for ep in episodes.values()
    ]
    videos = corpus.videos if corpus is not None else []
    plan = plan_pairs(infos + [v.info for v in videos], config)
    builder = SampleBuilder(config, AuditMasks.load(dataset), reference, ranking, plan)

    files_out = OutputFiles.start(out)
    written: list[ShardInfo] = []
    counts: dict[str, int] = {}
    total, done = len(infos) + len(videos), 0
    attached: dict[str, list] = defaultdict(list)  # parent id -> its matched videos
    unattached: dict[str, list] = defaultdict(list)  # split -> videos without a parent
    for video in videos:
        if video.matched_parent is not None:
            attached[video.matched_parent].append(video)
        else:
            unattached[video.info.split].append(video)

    spool = None
    if isinstance(engine, LocalEngine):  # its workers share this disk: tables come as files
        spool = out / ".work" / "spool"
        shutil.rmtree(spool, ignore_errors=True)
        spool.mkdir(parents=True)
    spool_name = None if spool is None else str(spool)

    def items(split: str):  # blocks read by absolute path (the manifest names DATASET as given)
        for block in step_blocks(dataset.absolute(), split, parents_per_item):
            mine = {p: attached[p] for p in block.parents if p in attached}
            videos = [v.info.trajectory_id for found in mine.values() for v in found]
            yield _LabelItem(
                builder.for_item(list(block.parents), [*block.parents, *videos]),
                block,
                {p: episodes[p] for p in block.parents},
                mine,
                spool=spool_name,
            )
        lone = unattached[split]
        for start in range(0, len(lone), parents_per_item):
            part = lone[start : start + parents_per_item]
            ids = [v.info.trajectory_id for v in part]
            yield _LabelItem(builder.for_item([], ids), None, {}, {}, tuple(part), spool_name)

    needs = [dataset, *([corpus.root] if corpus is not None else [])]
    stage = Needing.of(_label_item, needs)  # what every worker reads
    for split in SPLITS:
        writer = ShardWriter(
            out, split, SAMPLE_SCHEMA, stem="samples", table="sample", on_create=files_out.create
        )
        count = 0
        for result, trajectories in map_ordered(engine, stage, items(split), window=16):
            for table in _unspooled(result):
                writer.write(table)
                count += table.num_rows
            done += trajectories
            if progress:
                progress("label", done, total)
        shards = writer.close()  # the last views of spooled files are written
        if spool is not None:
            for spooled in spool.iterdir():
                spooled.unlink()
        if count:
            counts[split] = count
            written += shards
    if corpus is not None:
        write_table_atomic(files_out.create(out / MATCHES), match_table(corpus.records))
        written.append(table_info(out, out / MATCHES, "parent_matches", "all", len(corpus.records)))
    pairs = pa.Table.from_pylist(
        sorted(plan.pairs, key=lambda p: p["pair_id"]), schema=PREFERENCE_SCHEMA
    )
    write_table_atomic(files_out.create(out / "preferences.parquet"), pairs)
    written.append(
        table_info(out, out / "preferences.parquet", "preferences", "all", pairs.num_rows)
    )
    if spool is not None:
        shutil.rmtree(spool)
    files_out.remove_stale()
    by_kind: dict[str, int] = defaultdict(int)
    for p in plan.pairs:
        by_kind[p["pair_kind"]] += 1
    report = LabelReport(
        str(out),
        counts,
        pairs.num_rows,
        dict(by_kind),
        dict(plan.skipped),
        ranking_skipped,
        {k: list(v) for k, v in sorted(reference.items())},
    )
    atomic_write_json(
        out / MANIFEST,
        {
            "fierce_version": __version__,
            "schema_version": SAMPLE_SCHEMA_VERSION,
            "table": "samples",
            "dataset": str(dataset),
            "dataset_run_key": dataset_manifest.get("run_key"),
            "config": config.to_json(),
            "reference_policy": report.reference_policy,
            "counts": {"samples": counts, "preference_pairs": pairs.num_rows, **by_kind},
            "corpus": corpus.summary() if corpus is not None else None,
            "files": [s.__dict__ for s in written],
        },
    )
    files_out.finish()
    mark_verified(out)
    return report
