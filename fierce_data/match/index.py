"""The parent index: every parent frame's hashes, per view, crop and region.

**Index.** :class:`ParentIndex` holds, per parent and camera view, the hashes (uint64, crops
x regions x steps), step numbers and step times in flat arrays; built once from the datasets
(:meth:`ParentIndex.build`), saved to and loaded from one Parquet file.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..dataset.split import normalize_task
from .fingerprint import DEFAULT_CROPS, FINGERPRINT, REGIONS, fingerprints

INDEX_VERSION = "1"


@dataclass(frozen=True)
class ParentEntry:
    """One camera view of one parent episode in the index."""

    parent_id: str
    split: str
    source: str
    task: str | None
    view: str
    num_steps: int  # steps of the episode (hashed ones may be fewer)
    offset: int  # into the index's flat arrays
    length: int  # hashed steps

    @property
    def task_key(self) -> str:
        return normalize_task(self.task)


INDEX_SCHEMA = pa.schema(
    [
        ("parent_id", pa.string(), False),
        ("split", pa.string(), False),
        ("source", pa.string(), False),
        ("task", pa.string()),
        ("view", pa.string(), False),
        ("num_steps", pa.int32(), False),
        ("steps", pa.list_(pa.int32()), False),  # step numbers of the hashed frames
        ("timestamps_ns", pa.list_(pa.int64()), False),
        ("hashes", pa.list_(pa.uint64()), False),  # crops x regions x len(steps), C order
    ]
)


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

    @classmethod
    def build(
        cls,
        datasets: Iterable[Path],
        *,
        views: Sequence[str] | None = None,
        crops: Sequence[float] = DEFAULT_CROPS,
        exclude: Iterable[str] = (),
    ) -> ParentIndex:
        """Hash every parent of restored fierce datasets (each split of their manifests).
        ``views`` limits the camera views; ``exclude`` leaves parents out. A frame that does
        not decode is an error record (quarantine fields) and its step is left out; so is a
        frame without contrast."""
        import cv2

        from ..dataset.shards import episode_steps, read_manifest

        excluded = set(exclude)
        windows = [(c, 0.0, 0.0) for c in crops]
        entries: list[ParentEntry] = []
        parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        errors: list[dict] = []
        keys: list[str] = []
        offset = 0
        for dataset in datasets:
            dataset = Path(dataset)
            manifest = read_manifest(dataset)
            keys.append(str(manifest.get("run_key")))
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
                            image = cv2.imdecode(
                                np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE
                            )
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
                            offset,
                            len(keep),
                        )
                        entries.append(entry)
                        parts.append((numbers[keep], stamps[keep], hashes[:, :, informative]))
                        offset += len(keep)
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

    def save(self, path: Path) -> Path:
        """One Parquet row per (parent, view); crops, regions and fingerprint in the schema
        metadata. Written to a temporary name, then renamed."""
        columns: dict[str, list] = {name: [] for name in INDEX_SCHEMA.names}
        for entry in self.entries:
            hashes, steps, times = self.entry_arrays(entry)
            for name in ("parent_id", "split", "source", "task", "view", "num_steps"):
                columns[name].append(getattr(entry, name))
            columns["steps"].append(steps)
            columns["timestamps_ns"].append(times)
            columns["hashes"].append(np.ascontiguousarray(hashes).reshape(-1))
        metadata = {
            "fierce.table": "parent_index",
            "fierce.index_version": INDEX_VERSION,
            "fierce.fingerprint": FINGERPRINT,
            "fierce.crops": json.dumps(self.crops),
            "fierce.regions": json.dumps(self.regions),
            "fierce.datasets": json.dumps(self.datasets),
        }
        table = pa.table(columns, schema=INDEX_SCHEMA.with_metadata(metadata))
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        pq.write_table(table, tmp, compression="zstd")
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: Path) -> ParentIndex:
        table = pq.read_table(path)
        metadata = {k.decode(): v.decode() for k, v in (table.schema.metadata or {}).items()}
        if metadata.get("fierce.fingerprint") != FINGERPRINT:
            raise ValueError(
                f"{path}: fingerprint {metadata.get('fierce.fingerprint')!r} is not "
                f"{FINGERPRINT!r}; rebuild the index"
            )
        crops = tuple(json.loads(metadata["fierce.crops"]))
        regions = tuple(json.loads(metadata["fierce.regions"]))
        steps = table.column("steps").combine_chunks()
        lengths = np.diff(steps.offsets.to_numpy()).astype(int)
        offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(int)
        flat = table.column("hashes").combine_chunks().values.to_numpy()
        blocks, start = [], 0
        for length in lengths:
            size = len(crops) * len(regions) * length
            blocks.append(flat[start : start + size].reshape(len(crops), len(regions), length))
            start += size
        hashes = (
            np.concatenate(blocks, axis=2)
            if blocks
            else np.zeros((len(crops), len(regions), 0), np.uint64)
        )
        rows = table.select(["parent_id", "split", "source", "task", "view", "num_steps"])
        entries = [
            ParentEntry(
                r["parent_id"],
                r["split"],
                r["source"],
                r["task"],
                r["view"],
                r["num_steps"],
                int(o),
                int(n),
            )
            for r, o, n in zip(rows.to_pylist(), offsets, lengths, strict=True)
        ]
        return cls(
            entries,
            steps.values.to_numpy(),
            table.column("timestamps_ns").combine_chunks().values.to_numpy(),
            hashes,
            crops,
            regions,
            datasets=json.loads(metadata.get("fierce.datasets", "[]")),
        )

    def fits(self, datasets: Iterable[Path]) -> bool:
        """Whether the index was built from these datasets as they are now (run keys)."""
        from ..dataset.shards import read_manifest

        return self.datasets == tuple(str(read_manifest(Path(d)).get("run_key")) for d in datasets)

    @classmethod
    def kept_at(cls, path: Path, datasets: Sequence[Path]) -> ParentIndex:
        """The index saved at ``path`` when it was built from ``datasets`` as they are now;
        built and saved there when there is none. A stale or unreadable file raises
        ValueError naming it (it is never silently rebuilt over)."""
        path = Path(path)
        if not path.exists():
            index = cls.build(datasets)
            index.save(path)
            return index
        try:
            index = cls.load(path)
        except (OSError, KeyError, pa.ArrowException) as err:
            raise ValueError(f"{path}: not a readable parent index: {err}") from None
        if not index.fits(datasets):
            raise ValueError(
                f"{path}: built from another version of {', '.join(map(str, datasets))}; "
                "remove it to rebuild"
            )
        return index


def _manifest_splits(dataset: Path, manifest: dict) -> list[str]:
    by_split = (manifest.get("counts") or {}).get("by_split") or {}
    splits = sorted(s for s, n in by_split.items() if n)
    return [s for s in splits if (dataset / s / "episodes.parquet").exists()]
