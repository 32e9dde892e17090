"""The parent index: every parent frame's hashes, per view, crop and region.

**Index.** :class:`ParentIndex` holds, per parent and camera view, the hashes (uint64, crops
x regions x steps), step numbers and step times in flat arrays, in memory; built from the
datasets (:meth:`ParentIndex.build`) or from decoded videos. Matching reads an index through
``task_keys``, ``entries_of`` and ``entry_arrays`` only, which the on-disk, partitioned index
(:class:`fierce_data.match.disk_index.DiskParentIndex`) answers the same way.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol

import numpy as np
import pyarrow.parquet as pq

from ..dataset.split import normalize_task
from .fingerprint import DEFAULT_CROPS, REGIONS, fingerprints


@dataclass(frozen=True)
class ParentEntry:
    """One camera view of one parent episode in the index."""

    parent_id: str
    split: str
    source: str
    task: str | None
    view: str
    num_steps: int  # steps of the episode (hashed ones may be fewer)
    offset: int  # into the index's flat arrays (of its partition, on disk)
    length: int  # hashed steps
    partition: str = ""  # on disk: the partition holding its arrays

    @property
    def task_key(self) -> str:
        return normalize_task(self.task)


class FingerprintIndex(Protocol):
    """What matching reads of an index (:class:`ParentIndex`, or the on-disk one)."""

    crops: tuple[float, ...]
    errors: list[dict]

    @property
    def sources(self) -> list[str]: ...

    def task_keys(self, sources: Sequence[str]) -> list[str]: ...

    def entries_of(
        self, sources: Sequence[str], task_keys: Iterable[str] | None = None
    ) -> list[ParentEntry]: ...

    def entry_arrays(self, entry: ParentEntry) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


class ParentIndex:
    """Perceptual hashes of every parent frame, per view, crop and region, for matching.
    ``hashes`` is uint64 (crops, regions, total steps); an entry is a slice of the last axis."""

    def __init__(
        self,
        entries: list[ParentEntry],
        steps: np.ndarray,
        timestamps_ns: np.ndarray,
        hashes: np.ndarray,
        crops: Sequence[float] = DEFAULT_CROPS,
        regions: Sequence[float] = REGIONS,
        errors: list[dict] | None = None,
        datasets: Sequence[str] = (),
    ):
        self.entries = entries
        self.datasets = tuple(datasets)  # run keys of the dataset manifests it was built from
        self.steps = np.asarray(steps, np.int32)
        self.timestamps_ns = np.asarray(timestamps_ns, np.int64)
        self.hashes = np.asarray(hashes, np.uint64)
        self.crops = tuple(float(c) for c in crops)
        self.regions = tuple(float(r) for r in regions)
        self.errors = errors or []
        expected = (len(self.crops), len(self.regions), len(self.steps))
        if self.hashes.shape != expected:
            raise ValueError(f"hash array {self.hashes.shape} does not fit {expected}")

    def __len__(self) -> int:
        return len(self.entries)

    @property
    def parent_ids(self) -> list[str]:
        return sorted({e.parent_id for e in self.entries})

    @property
    def sources(self) -> list[str]:
        return sorted({e.source for e in self.entries})

    def entry_arrays(self, entry: ParentEntry) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(hashes (crops, regions, n), step numbers (n,), timestamps_ns (n,)) of an entry."""
        s = slice(entry.offset, entry.offset + entry.length)
        return self.hashes[:, :, s], self.steps[s], self.timestamps_ns[s]

    def views(self):
        """(entry, step numbers, timestamps_ns, hashes) of every entry, in order."""
        for entry in self.entries:
            hashes, steps, times = self.entry_arrays(entry)
            yield entry, steps, times, hashes

    def task_keys(self, sources: Sequence[str]) -> list[str]:
        """The normalized tasks of these sources' parents, sorted."""
        wanted = set(sources)
        return sorted({e.task_key for e in self.entries if e.source in wanted})

    def entries_of(
        self, sources: Sequence[str], task_keys: Iterable[str] | None = None
    ) -> list[ParentEntry]:
        """The entries of these sources (and of these normalized tasks only, when given), in
        index order."""
        wanted, tasks = set(sources), None if task_keys is None else set(task_keys)
        return [
            e for e in self.entries if e.source in wanted and (tasks is None or e.task_key in tasks)
        ]

    @classmethod
    def build(
        cls,
        datasets: Iterable[Path],
        *,
        views: Sequence[str] | None = None,
        crops: Sequence[float] = DEFAULT_CROPS,
        exclude: Iterable[str] = (),
    ) -> ParentIndex:
        """Hash every parent of restored fierce datasets in memory (:func:`hashed_views`)."""
        entries: list[ParentEntry] = []
        parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        errors: list[dict] = []
        keys: list[str] = []
        offset = 0
        for dataset in datasets:
            keys.append(dataset_key(Path(dataset)))
            for entry, numbers, stamps, hashes in hashed_views(
                Path(dataset), errors, views=views, crops=crops, exclude=exclude
            ):
                entries.append(replace(entry, offset=offset))
                parts.append((numbers, stamps, hashes))
                offset += entry.length
        return cls._of_parts(entries, parts, crops, errors, keys)

    @classmethod
    def _of_parts(cls, entries, parts, crops, errors=None, keys=()) -> ParentIndex:
        """The index of entries and their (steps, timestamps_ns, hashes) parts, in order."""
        if parts:
            steps_all = np.concatenate([p[0] for p in parts])
            times_all = np.concatenate([p[1] for p in parts])
            hashes_all = np.concatenate([p[2] for p in parts], axis=2)
        else:
            steps_all, times_all = np.zeros(0, np.int32), np.zeros(0, np.int64)
            hashes_all = np.zeros((len(crops), len(REGIONS), 0), np.uint64)
        return cls(entries, steps_all, times_all, hashes_all, crops, REGIONS, errors, keys)

    @classmethod
    def of_videos(
        cls,
        videos: dict[str, tuple[np.ndarray, np.ndarray]],
        source: str,
        crops: Sequence[float] = DEFAULT_CROPS,
    ) -> ParentIndex:
        """An index of decoded videos (id -> (frames, times in s)), each as a parent of
        ``source`` with one view: how unmatched corpus videos are compared with each other."""
        windows = [(c, 0.0, 0.0) for c in crops]
        entries, parts, offset = [], [], 0
        for name, (frames, times_s) in sorted(videos.items()):
            hashes, informative = fingerprints(frames, windows)
            keep = np.flatnonzero(informative)
            entries.append(
                ParentEntry(name, "", source, None, "video", len(frames), offset, len(keep))
            )
            stamps = np.round(np.asarray(times_s, np.float64) * 1e9).astype(np.int64)
            parts.append((keep.astype(np.int32), stamps[keep], hashes[:, :, keep]))
            offset += len(keep)
        return cls._of_parts(entries, parts, crops)

    def drop(self, parent_ids: Iterable[str]) -> ParentIndex:
        """The index without some parents (the arrays are shared, not copied)."""
        gone = set(parent_ids)
        kept = [e for e in self.entries if e.parent_id not in gone]
        return ParentIndex(
            kept,
            self.steps,
            self.timestamps_ns,
            self.hashes,
            self.crops,
            self.regions,
            self.errors,
            self.datasets,
        )


def dataset_key(dataset: Path) -> str:
    """What identifies a dataset's contents: its manifest's run key."""
    from ..dataset.verify import read_manifest

    return str(read_manifest(dataset).get("run_key"))


def hashed_views(
    dataset: Path,
    errors: list[dict],
    *,
    views: Sequence[str] | None = None,
    crops: Sequence[float] = DEFAULT_CROPS,
    exclude: Iterable[str] = (),
):
    """(entry, step numbers, timestamps_ns, hashes (crops, regions, n)) of every (parent,
    camera view) of a restored fierce dataset (each split of its manifest), one episode in
    memory at a time; the entries' offsets are 0. ``views`` limits the camera views;
    ``exclude`` leaves parents out. A frame that does not decode is appended to ``errors``
    (quarantine fields) and its step left out; so is a frame without contrast."""
    import cv2

    from ..dataset.shards import episode_steps
    from ..dataset.verify import read_manifest

    excluded = set(exclude)
    windows = [(c, 0.0, 0.0) for c in crops]
    manifest = read_manifest(dataset)
    for split in _manifest_splits(dataset, manifest):
        episodes = pq.read_table(
            dataset / split / "episodes.parquet",
            columns=["parent_id", "source", "task", "camera_views", "num_steps"],
        ).to_pylist()
        meta = {e["parent_id"]: e for e in episodes}
        for parent_id, steps in episode_steps(dataset, split):
            if parent_id in excluded or parent_id not in meta:
                continue
            episode = meta[parent_id]
            numbers = steps["step"].to_numpy().astype(np.int32)
            stamps = steps["timestamp_ns"].to_numpy().astype(np.int64)
            for view in episode["camera_views"]:
                if views is not None and view not in views:
                    continue
                column = f"camera_{view}"
                images, rows = [], []
                for row, data in enumerate(steps[column].to_list()):
                    if data is None:
                        continue
                    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
                    if image is None:
                        errors.append(
                            {
                                "input_path": str(dataset / split),
                                "episode_key": f"{parent_id} step {int(numbers[row])}",
                                "stage": "fingerprint",
                                "topic": None,
                                "field": column,
                                "reason": "frame does not decode",
                            }
                        )
                        continue
                    images.append(image)
                    rows.append(row)
                hashes, informative = fingerprints(images, windows)
                keep = np.asarray(rows, int)[informative]
                entry = ParentEntry(
                    parent_id,
                    split,
                    episode["source"],
                    episode["task"],
                    view,
                    int(episode["num_steps"]),
                    0,
                    len(keep),
                )
                yield entry, numbers[keep], stamps[keep], hashes[:, :, informative]


def _manifest_splits(dataset: Path, manifest: dict) -> list[str]:
    by_split = (manifest.get("counts") or {}).get("by_split") or {}
    splits = sorted(s for s, n in by_split.items() if n)
    return [s for s in splits if (dataset / s / "episodes.parquet").exists()]
