"""What a sample directory holds: the shards of each split its manifest lists, and the
chunk and state widths every stream of the directory pads to."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from fierce_data.dataset.schema import SPLITS
from fierce_data.label.manifest import read_sample_manifest

from .fields import SampleDataError


def as_tuple(value: str | Sequence[str] | None) -> tuple[str, ...] | None:
    if value is None:
        return None
    return (value,) if isinstance(value, str) else tuple(value)


def sample_files(samples: Path, splits: str | Sequence[str]) -> list[Path]:
    """The sample shards of ``splits`` listed in the directory's manifest, in split then path
    order. An unknown split, a split without samples or a listed file that is gone raises, and
    so does a directory whose files differ from its manifest (:func:`read_sample_manifest`
    verifies it)."""
    samples = Path(samples)
    manifest = read_sample_manifest(samples)
    wanted = as_tuple(splits) or ()
    if not wanted:
        raise ValueError("no split given")
    unknown = [s for s in wanted if s not in SPLITS]
    if unknown:
        raise ValueError(f"unknown split {unknown[0]!r}; the splits are {list(SPLITS)}")
    by_split: dict[str, list[Path]] = defaultdict(list)
    for entry in manifest.get("files", []):
        if entry.get("table") == "sample":
            by_split[entry["split"]].append(samples / entry["path"])
    files = []
    for split in wanted:
        if not by_split.get(split):
            present = sorted(by_split, key=SPLITS.index)
            raise ValueError(
                f"{samples}: no samples of split {split!r} (splits with samples: {present})"
            )
        for path in sorted(by_split[split]):
            if not path.exists():
                raise FileNotFoundError(f"{path}: listed in {samples}/manifest.json but missing")
            files.append(path)
    return files


def check_columns(path: Path, schema: pa.Schema, columns: Sequence[str]) -> None:
    missing = [c for c in columns if c not in schema.names]
    if missing:
        raise SampleDataError(f"{path}: not a sample shard: no field {missing[0]!r}")


def _max_list_length(values: pa.ChunkedArray) -> int:
    if values.null_count == len(values):
        return 0
    return int(pc.max(pc.list_value_length(values)).as_py() or 0)


def sample_chunk_shape(samples: Path) -> tuple[int, int]:
    """(H_max, D_max): the most rows and dimensions of any command or ranking chunk of any
    split of a sample directory (at least (1, 1)), read from the chunk columns alone. Computed
    over every split so that every stream of one directory pads alike."""
    samples = Path(samples)
    manifest = read_sample_manifest(samples)
    horizon, dims = 1, 1
    for split in sorted({e["split"] for e in manifest.get("files", []) if e["table"] == "sample"}):
        for path in sample_files(samples, split):
            columns = ["horizon", "chunk", "ranking_chunks_plus", "ranking_chunks_minus"]
            with pq.ParquetFile(path) as shard:
                check_columns(path, shard.schema_arrow, columns)
                for group in range(shard.num_row_groups):
                    table = shard.read_row_group(group, columns=columns)
                    chunks = [table["chunk"]] + [
                        pc.list_flatten(table[c]) for c in columns[2:] if len(table[c])
                    ]
                    for chunk in chunks:
                        horizon = max(horizon, _max_list_length(chunk))
                        if len(chunk):
                            dims = max(dims, _max_list_length(pc.list_flatten(chunk)))
                    top = pc.max(table["horizon"]).as_py()
                    horizon = max(horizon, int(top or 0))
    return horizon, dims


def sample_state_dim(samples: Path) -> int:
    """The widest proprio state of any window of any split of a sample directory (0 when
    none is stored, or the directory predates stored states)."""
    samples = Path(samples)
    manifest = read_sample_manifest(samples)
    widest = 0
    for split in sorted({e["split"] for e in manifest.get("files", []) if e["table"] == "sample"}):
        for path in sample_files(samples, split):
            with pq.ParquetFile(path) as shard:
                if "window_states" not in shard.schema_arrow.names:
                    continue
                for group in range(shard.num_row_groups):
                    states = shard.read_row_group(group, columns=["window_states"])
                    widest = max(widest, _max_list_length(pc.list_flatten(states["window_states"])))
    return widest
