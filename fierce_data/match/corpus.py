"""Matching a whole corpus: :func:`match_corpus` matches every trajectory of a Robometer
corpus, here or in worker processes (each opens the disk index once and loads its own
sentence-embedding model), a video that does not decode giving an ``unreadable_video`` record
and an error record; then :func:`group_unmatched` groups the near-duplicates among the
trajectories no parent accepted, so that they split together.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

from .alignment import MatchSettings
from .candidates import TaskEmbedder
from .index import FingerprintIndex, ParentIndex
from .matcher import MatchRecord, match_frames


def match_corpus(
    corpus,
    index: FingerprintIndex,
    source_map: dict[str, str | Sequence[str]],
    settings: MatchSettings = MatchSettings(),
    *,
    embedder: TaskEmbedder | None = None,
    progress: Callable[[int, int], None] | None = None,
    workers: int = 1,
    batch: int = 16,
    engine=None,
) -> tuple[list[MatchRecord], list[dict]]:
    """Match every trajectory of a :class:`~fierce_data.ingest.robometer_corpus.RobometerCorpus`,
    in corpus order, against a :class:`ParentIndex` or a
    :class:`~fierce_data.match.disk_index.DiskParentIndex`. A video that does not decode gives
    an ``unreadable_video`` record and an error record. With ``workers`` > 1 (a local process
    pool) or an ``engine``, batches of ``batch`` trajectories are matched as work items; each
    worker opens the disk index once, by its absolute path (an in-memory one is first written
    to a temporary directory, which the workers must see: the Ray engine checks that every
    node sees it and the corpus) and, when ``embedder`` is given, loads its own
    sentence-embedding model."""
    import tempfile

    from ..engine import Needing
    from ..engine.local import LocalEngine
    from .disk_index import DiskParentIndex

    if engine is None and workers > 1:
        engine = LocalEngine(workers)

    trajectories = list(corpus.trajectories)
    total, done = len(trajectories), 0
    found: dict[int, tuple[MatchRecord, dict | None]] = {}
    with tempfile.TemporaryDirectory(prefix="fierce-index-") as tmp:
        if engine is not None:
            if not isinstance(index, DiskParentIndex):
                index = DiskParentIndex.write(
                    Path(tmp) / "index", index.views(), crops=index.crops, errors=index.errors
                )
            opened = (str(Path(index.root).absolute()), index.datasets)
            embeddings = embedder is not None  # each worker loads its own model
            jobs = [
                (
                    opened,
                    start,
                    trajectories[start : start + batch],
                    source_map,
                    settings,
                    embeddings,
                )
                for start in range(0, total, batch)
            ]
            needs = [opened[0], corpus.root]
            results = engine.map_unordered(Needing.of(_match_batch, needs), jobs)
        else:
            results = (
                [(n, *_match_one(t, index, source_map, settings, embedder))]
                for n, t in enumerate(trajectories)
            )
        for part in results:
            for number, record, error in part:
                found[number] = (record, error)
            done += len(part)
            if progress is not None:
                progress(done, total)
    records = [found[n][0] for n in range(total)]
    errors = [found[n][1] for n in range(total) if found[n][1] is not None]
    return group_unmatched(trajectories, records, settings), errors


def group_unmatched(
    trajectories: Sequence, records: Sequence[MatchRecord], settings: MatchSettings
) -> list[MatchRecord]:
    """Near-duplicate videos among those no parent accepted, grouped so that they split
    together: each is matched (by frames alone, with the same rules) against the others of
    its data source, and every group of videos joined by accepted matches is named by its
    smallest trajectory id (``duplicate_of`` on the others). Their frames are decoded again;
    the cost grows with the square of the unmatched videos of one data source."""
    unmatched = [
        (t, r)
        for t, r in zip(trajectories, records, strict=True)
        if not r.accepted and r.reason not in ("unreadable_video", "no_frames")
    ]
    by_source: dict[str, list] = {}
    for trajectory, record in unmatched:
        by_source.setdefault(record.data_source or "", []).append(trajectory)
    group: dict[str, str] = {}  # trajectory id -> the id naming its group (union-find)
    copies = replace(settings, min_margin=0.0)  # two copies of a third are no ambiguity

    def root(name: str) -> str:
        while group.get(name, name) != name:
            name = group[name]
        return name

    for source, members in sorted(by_source.items()):
        if len(members) < 2:
            continue
        videos = {t.id: t.decode() for t in members}
        index = ParentIndex.of_videos(videos, source)
        for trajectory in members:
            frames, times = videos[trajectory.id]
            found = match_frames(
                trajectory.id,
                frames,
                times,
                index.drop([trajectory.id]),
                data_source=source,
                source_map={source: source},
                settings=copies,
            )
            if found.accepted:
                a, b = sorted((root(trajectory.id), root(found.parent_id)))
                group[b] = a
    return [
        replace(r, duplicate_of=root(r.trajectory_id))
        if root(r.trajectory_id) != r.trajectory_id
        else r
        for r in records
    ]


_WORKER: dict[str, object] = {}  # a worker's open disk index and embedder, loaded once


def _match_batch(job) -> list[tuple[int, MatchRecord, dict | None]]:
    opened, start, trajectories, source_map, settings, embeddings = job
    if _WORKER.get("opened") != opened:
        from .disk_index import DiskParentIndex

        root, datasets = opened
        _WORKER.update(opened=opened, index=DiskParentIndex(Path(root), datasets))
    embedder = None
    if embeddings:
        if "embedder" not in _WORKER:
            _WORKER["embedder"] = TaskEmbedder()
        embedder = _WORKER["embedder"]
    return [
        (start + k, *_match_one(t, _WORKER["index"], source_map, settings, embedder))
        for k, t in enumerate(trajectories)
    ]


def _match_one(
    trajectory,
    index: FingerprintIndex,
    source_map: dict[str, str | Sequence[str]],
    settings: MatchSettings,
    embedder: TaskEmbedder | None,
) -> tuple[MatchRecord, dict | None]:
    from ..ingest.robometer_corpus import STAGE_DECODE, RobometerError

    try:
        frames, times = trajectory.decode()
    except RobometerError as err:
        record = MatchRecord(
            trajectory.id,
            trajectory.data_source,
            trajectory.task,
            source=None,
            source_mapping="not_matched",
            task_match="not_matched",
            candidates=0,
            num_frames=0,
            parent_id=None,
            parent_split=None,
            view=None,
            crop=None,
            confidence=None,
            runner_up_parent_id=None,
            runner_up_confidence=None,
            time_ratio=None,
            accepted=False,
            reason="unreadable_video",
            notes=(str(err),),
        )
        return record, err.record(STAGE_DECODE)
    record = match_frames(
        trajectory.id,
        frames,
        times,
        index,
        data_source=trajectory.data_source,
        task=trajectory.task,
        source_map=source_map,
        settings=settings,
        embedder=embedder,
    )
    return record, None
