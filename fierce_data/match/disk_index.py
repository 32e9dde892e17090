"""The parent index on disk: partitioned by (dataset, source, task), memory-mapped.

An in-memory :class:`~fierce_data.match.index.ParentIndex` costs about 220 bytes per parent
frame (13 crops x 2 regions of 64-bit hashes, a step number and a time): 2 GB for 10 M frames,
more than a worker should hold, and copied into every process that matches. On disk the
fingerprints are cut the way candidates are searched: a video is compared with the parents of
its source and task only (:mod:`fierce_data.match.candidates`), so each (dataset, source,
normalized task) is a partition of its own, and matching a video opens the partitions of its
candidate tasks alone. Layout of an index directory::

    manifest.json                 format, fingerprint, crops, regions, the datasets (path,
                                  run key) and every partition (source, task, counts)
    <partition>/entries.parquet   one row per (parent, camera view): its slice of the arrays
    <partition>/hashes.u64        uint64: each entry's (crops, regions, frames) block in turn
    <partition>/steps.i32         int32 step number of each frame
    <partition>/times.i64         int64 timestamp_ns of each frame

The arrays are raw little-endian files opened with ``numpy.memmap``: a process maps what it
reads and the page cache is shared by every process (and Ray worker) on the machine, so nothing
is copied per task. At most ``open_partitions`` partitions are mapped at a time (least
recently used closed first).

**Building** is incremental (:meth:`DiskParentIndex.update`): a dataset already in the index
with the same run key is left as it is, a new one adds its partitions, and one whose run key
changed (restored again) has its partitions replaced. Hashing streams one episode at a time
into the partitions' files; the manifest is written last (atomically), so an interrupted
build leaves the previous index readable. One process builds at a time.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections import OrderedDict
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..dataset.shards import atomic_write_json
from ..errors import FierceError
from .fingerprint import DEFAULT_CROPS, FINGERPRINT, REGIONS
from .index import ParentEntry, dataset_key, hashed_views

FORMAT = "fierce-parent-index"
VERSION = 1
ENTRY_SCHEMA = pa.schema(
    [
        ("order", pa.int64(), False),  # position in build order (datasets, splits, parents)
        ("parent_id", pa.string(), False),
        ("split", pa.string(), False),
        ("source", pa.string(), False),
        ("task", pa.string()),
        ("view", pa.string(), False),
        ("num_steps", pa.int32(), False),
        ("offset", pa.int64(), False),  # first frame in the partition's arrays
        ("length", pa.int64(), False),
    ]
)
ARRAYS = {
    "hashes": ("hashes.u64", "<u8"),
    "steps": ("steps.i32", "<i4"),
    "times": ("times.i64", "<i8"),
}


class ParentIndexError(FierceError, ValueError):
    """A directory that is not a readable parent index, or one of other fingerprints."""


def partition_name(run_key: str, source: str, task_key: str) -> str:
    digest = hashlib.sha1(f"{run_key}\0{source}\0{task_key}".encode()).hexdigest()
    return f"p-{digest[:20]}"


class _PartitionWriter:
    """Appends (parent, view) entries to one partition's files."""

    def __init__(self, root: Path, name: str, source: str, task_key: str):
        self.directory = root / name
        if self.directory.exists():
            shutil.rmtree(self.directory)  # left by an interrupted build
        self.directory.mkdir(parents=True)
        self.name, self.source, self.task_key = name, source, task_key
        self.rows: list[dict] = []
        self.frames = 0

    def add(self, order: int, entry: ParentEntry, steps, times, hashes) -> None:
        row = {k: getattr(entry, k) for k in ("parent_id", "split", "source", "task", "view")}
        row.update(order=order, num_steps=entry.num_steps, offset=self.frames, length=len(steps))
        self.rows.append(row)
        # each entry's hashes one contiguous (crops, regions, n) block: a view of the file
        values = {"hashes": hashes, "steps": steps, "times": times}
        for key, (filename, dtype) in ARRAYS.items():
            # opened per entry: a dataset of many tasks would hold too many files open
            with open(self.directory / filename, "ab") as out:
                out.write(np.ascontiguousarray(values[key], dtype=dtype).tobytes())
        self.frames += len(steps)

    def close(self) -> dict:
        pq.write_table(
            pa.Table.from_pylist(self.rows, schema=ENTRY_SCHEMA),
            self.directory / "entries.parquet",
        )
        return {
            "name": self.name,
            "source": self.source,
            "task_key": self.task_key,
            "entries": len(self.rows),
            "frames": self.frames,
        }


class IndexWriter:
    """Writes the partitions of one dataset (or of any entries given with a run key)."""

    def __init__(self, root: Path, run_key: str):
        self.root, self.run_key = Path(root), run_key
        self.writers: dict[tuple[str, str], _PartitionWriter] = {}
        self.order = 0

    def add(self, entry: ParentEntry, steps, times, hashes) -> None:
        key = (entry.source, entry.task_key)
        writer = self.writers.get(key)
        if writer is None:
            name = partition_name(self.run_key, *key)
            writer = self.writers[key] = _PartitionWriter(self.root, name, *key)
        writer.add(self.order, entry, steps, times, hashes)
        self.order += 1

    def close(self) -> list[dict]:
        return [w.close() for _, w in sorted(self.writers.items())]


class DiskParentIndex:
    """A parent index directory, read through the interface matching uses (``sources``,
    ``task_keys``, ``entries_of``, ``entry_arrays``); ``datasets`` restricts it to some of
    its datasets' run keys (None: all)."""

    def __init__(
        self, root: Path, datasets: Sequence[str] | None = None, open_partitions: int = 64
    ):
        self.root = Path(root)
        manifest = read_index_manifest(self.root)
        self.crops = tuple(manifest["crops"])
        self.regions = tuple(manifest["regions"])
        known = [d["run_key"] for d in manifest["datasets"]]
        wanted = known if datasets is None else list(datasets)
        missing = [k for k in wanted if k not in known]
        if missing:
            raise ParentIndexError(f"{self.root}: holds no dataset of run key {missing[0]}")
        self.datasets = tuple(wanted)
        rank = {k: i for i, k in enumerate(known)}
        self.partitions = [
            p
            for d in sorted(manifest["datasets"], key=lambda d: rank[d["run_key"]])
            if d["run_key"] in wanted
            for p in d["partitions"]
        ]
        self._dataset_of = {
            p["name"]: rank[d["run_key"]] for d in manifest["datasets"] for p in d["partitions"]
        }
        self._by_name = {p["name"]: p for p in self.partitions}
        self._by_source: dict[str, list[dict]] = {}
        for p in self.partitions:
            self._by_source.setdefault(p["source"], []).append(p)
        self.errors = [
            e for d in manifest["datasets"] if d["run_key"] in wanted for e in d["errors"]
        ]
        self.open_partitions = open_partitions
        self._entries: OrderedDict[str, list[tuple[int, ParentEntry]]] = OrderedDict()
        self._arrays: OrderedDict[str, dict[str, np.ndarray]] = OrderedDict()
        self.opened: set[str] = set()  # partitions read since this index was opened

    def __len__(self) -> int:
        return sum(p["entries"] for p in self.partitions)

    @property
    def frames(self) -> int:
        return sum(p["frames"] for p in self.partitions)

    @property
    def sources(self) -> list[str]:
        return sorted({p["source"] for p in self.partitions})

    def task_keys(self, sources: Sequence[str]) -> list[str]:
        return sorted({p["task_key"] for s in set(sources) for p in self._by_source.get(s, ())})

    def entries_of(
        self, sources: Sequence[str], task_keys: Iterable[str] | None = None
    ) -> list[ParentEntry]:
        """The entries of these sources (and tasks), in build order, as the in-memory
        index of the same datasets lists them."""
        tasks = None if task_keys is None else set(task_keys)
        found = []
        for source in set(sources):
            for p in self._by_source.get(source, ()):
                if tasks is None or p["task_key"] in tasks:
                    rank = self._dataset_of[p["name"]]
                    found += [(rank, n, e) for n, e in self._partition_entries(p["name"])]
        return [e for _, _, e in sorted(found, key=lambda f: f[:2])]

    def _partition_entries(self, name: str) -> list[tuple[int, ParentEntry]]:
        if name in self._entries:
            self._entries.move_to_end(name)
            return self._entries[name]
        self.opened.add(name)
        rows = pq.read_table(self.root / name / "entries.parquet").to_pylist()
        entries = [
            (
                r["order"],
                ParentEntry(
                    r["parent_id"],
                    r["split"],
                    r["source"],
                    r["task"],
                    r["view"],
                    r["num_steps"],
                    r["offset"],
                    r["length"],
                    name,
                ),
            )
            for r in rows
        ]
        self._entries[name] = entries
        if len(self._entries) > self.open_partitions:
            self._entries.popitem(last=False)
        return entries

    def entry_arrays(self, entry: ParentEntry) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(hashes (crops, regions, n), step numbers (n,), timestamps_ns (n,)): views of the
        mapped files, read from disk as they are used."""
        arrays = self._arrays.get(entry.partition)
        if arrays is None:
            arrays = self._arrays[entry.partition] = self._map(entry.partition)
            if len(self._arrays) > self.open_partitions:
                self._arrays.popitem(last=False)  # unmapped when no view of it is left
        else:
            self._arrays.move_to_end(entry.partition)
        s = slice(entry.offset, entry.offset + entry.length)
        size = len(self.crops) * len(self.regions)
        block = arrays["hashes"][entry.offset * size : (entry.offset + entry.length) * size]
        hashes = block.reshape(len(self.crops), len(self.regions), entry.length)
        return hashes, arrays["steps"][s], arrays["times"][s]

    def _map(self, name: str) -> dict[str, np.ndarray]:
        self.opened.add(name)
        frames = self._by_name[name]["frames"]
        shapes = {"hashes": (frames * len(self.crops) * len(self.regions),)}
        out = {}
        for key, (filename, dtype) in ARRAYS.items():
            shape = shapes.get(key, (frames,))
            if frames == 0:
                out[key] = np.zeros(shape, dtype)
            else:
                out[key] = np.memmap(self.root / name / filename, dtype, "r", shape=shape)
        return out

    @classmethod
    def update(
        cls,
        root: Path,
        datasets: Sequence[Path],
        *,
        crops: Sequence[float] = DEFAULT_CROPS,
        progress=None,
    ) -> DiskParentIndex:
        """Bring the index at ``root`` up to date with ``datasets`` (created if absent) and
        return it restricted to them. ``progress(done, total)`` counts the datasets."""
        root = Path(root)
        manifest = (
            read_index_manifest(root) if (root / "manifest.json").exists() else _new_manifest(crops)
        )
        if tuple(manifest["crops"]) != tuple(float(c) for c in crops):
            raise ParentIndexError(
                f"{root}: built with crops {manifest['crops']}, not {list(crops)}; use "
                "another directory"
            )
        keys = []
        for done, dataset in enumerate(datasets, 1):
            dataset, key = Path(dataset), dataset_key(Path(dataset))
            keys.append(key)
            if not any(d["run_key"] == key for d in manifest["datasets"]):  # else: as it is
                errors: list[dict] = []
                writer = IndexWriter(root, key)
                for entry, steps, times, hashes in hashed_views(dataset, errors, crops=crops):
                    writer.add(entry, steps, times, hashes)
                record = {"path": str(dataset), "run_key": key, "errors": errors}
                record["partitions"] = writer.close()
                stale = [d for d in manifest["datasets"] if d["path"] == str(dataset)]
                kept = [d for d in manifest["datasets"] if d not in stale]
                manifest["datasets"] = [*kept, record]
                atomic_write_json(root / "manifest.json", manifest)
                for p in (p for d in stale for p in d["partitions"]):  # restored again since
                    shutil.rmtree(root / p["name"], ignore_errors=True)
            if progress:
                progress(done, len(datasets))
        if not (root / "manifest.json").exists():
            atomic_write_json(root / "manifest.json", manifest)
        return cls(root, keys)

    @classmethod
    def write(
        cls,
        root: Path,
        views: Iterable[tuple[ParentEntry, np.ndarray, np.ndarray, np.ndarray]],
        *,
        run_key: str = "in-memory",
        crops: Sequence[float] = DEFAULT_CROPS,
        errors: Sequence[dict] = (),
    ) -> DiskParentIndex:
        """A one-dataset index of (entry, step numbers, timestamps_ns, hashes (crops,
        regions, n)) views, streamed to disk: how worker processes get an index built in
        memory (:meth:`~fierce_data.match.index.ParentIndex.views`), and how a synthetic one
        is made."""
        root = Path(root)
        manifest = _new_manifest(crops)
        writer = IndexWriter(root, run_key)
        for entry, steps, times, hashes in views:
            writer.add(entry, steps, times, hashes)
        record = {"path": "", "run_key": run_key, "errors": list(errors)}
        record["partitions"] = writer.close()
        manifest["datasets"] = [record]
        atomic_write_json(root / "manifest.json", manifest)
        return cls(root)


def _new_manifest(crops: Sequence[float]) -> dict:
    return {
        "format": FORMAT,
        "version": VERSION,
        "fingerprint": FINGERPRINT,
        "crops": [float(c) for c in crops],
        "regions": list(REGIONS),
        "datasets": [],
    }


def read_index_manifest(root: Path) -> dict:
    path = Path(root) / "manifest.json"
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ParentIndexError(f"{root}: not a readable parent index: {err}") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise ParentIndexError(f"{root}: not a parent index ({path.name} is of another kind)")
    if manifest.get("fingerprint") != FINGERPRINT:
        raise ParentIndexError(
            f"{root}: fingerprint {manifest.get('fingerprint')!r} is not {FINGERPRINT!r}; "
            "rebuild the index in a new directory"
        )
    return manifest
