"""RLDS / TFDS datasets without TensorFlow: ``dataset_info.json``, ``features.json`` and the
TFRecord shards named by each split's ``filepathTemplate``.

Each record is one episode serialized as a ``tf.train.Example`` whose step fields are flattened
into keys such as ``steps/observation/image_0`` or ``steps/action/world_vector``. The feature
tree in ``features.json`` gives each leaf's shape, dtype and encoding, so steps are rebuilt as
arrays of shape (T, *shape); images stay encoded (one JPEG / PNG per step, every element of the
bytes list kept), text becomes ``str``. A declared shard that is missing, a record with a bad
checksum and an episode whose fields disagree are reported with file, offset and key; the
other episodes are still read.
"""

from __future__ import annotations

import json
import math
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import FierceError
from ..paths import contained
from .tf_example import ExampleError, parse_example
from .tfrecord import Record, RecordError, read_records

_DTYPES = {
    "float32": np.float32,
    "float64": np.float64,
    "int32": np.int32,
    "int64": np.int64,
    "uint8": np.uint8,
    "uint16": np.uint16,
    "int8": np.int8,
    "int16": np.int16,
    "bool": np.bool_,
    "string": object,
}


class RldsError(FierceError, ValueError):
    """A dataset, split, record or episode that cannot be read as declared."""

    def __init__(self, path: Path | str, message: str, offset: int | None = None, key: str = ""):
        where = f" record at byte offset {offset}:" if offset is not None else ""
        where += f" key {key}:" if key else ""
        super().__init__(f"{path}:{where} {message}")
        self.path, self.offset, self.key, self.detail = str(path), offset, key, message
        self.field = key  # the name quarantine records use


@dataclass(frozen=True)
class Leaf:
    """One feature leaf: its flattened key, kind, per-step shape, dtype and encoding."""

    key: str  # e.g. "steps/observation/image_0"
    kind: str  # "tensor", "image", "text"
    shape: tuple[int, ...]
    dtype: str
    encoding: str  # tensors: none | bytes | zlib; images: jpeg | png

    @property
    def per_step(self) -> bool:
        return self.key.startswith("steps/")


def _leaves(node: dict, prefix: str) -> list[Leaf]:
    """Flatten the features.json tree into leaves with TFDS's '/'-joined keys."""
    if "featuresDict" in node:
        out = []
        for name, child in node["featuresDict"]["features"].items():
            out += _leaves(child, f"{prefix}/{name}" if prefix else name)
        return out
    if "sequence" in node:  # a Dataset feature (the steps): its leaves are per step
        return _leaves(node["sequence"]["feature"], prefix)
    if "image" in node:
        image = node["image"]
        shape = tuple(int(d) for d in image["shape"]["dimensions"])
        return [Leaf(prefix, "image", shape, image["dtype"], image.get("encodingFormat", "png"))]
    if "text" in node:
        return [Leaf(prefix, "text", (), "string", "none")]
    if "tensor" in node:
        tensor = node["tensor"]
        shape = tuple(int(d) for d in tensor.get("shape", {}).get("dimensions", []))
        return [Leaf(prefix, "tensor", shape, tensor["dtype"], tensor.get("encoding", "none"))]
    raise RldsError(
        "features.json", f"unsupported feature {node.get('pythonClassName')!r}", key=prefix
    )


@dataclass(frozen=True)
class Split:
    name: str
    shards: tuple[Path, ...]  # present shard files, in order
    missing: tuple[Path, ...]  # declared but absent
    declared_episodes: int
    lengths: dict[Path, int] = field(default_factory=dict)  # episodes each shard declares


@dataclass
class RldsEpisode:
    """One episode: per-step arrays (T, *shape), encoded images (T bytes), texts (T str),
    and episode-level values."""

    split: str
    shard: Path
    offset: int
    index: int  # record index in its shard
    num_steps: int
    steps: dict[str, object] = field(default_factory=dict)  # key without the "steps/" prefix
    metadata: dict[str, object] = field(default_factory=dict)


class RldsDataset:
    """A TFDS dataset directory (e.g. ``bridge_dataset/1.0.0``)."""

    def __init__(self, directory: Path):
        self.directory = directory
        for name in ("dataset_info.json", "features.json"):
            try:
                document = json.loads((directory / name).read_text())
            except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
                raise RldsError(directory / name, f"not a readable TFDS file: {err}") from None
            if name == "dataset_info.json":
                self.info = document
            else:
                features = document
        try:
            self.name = self.info["name"]
            self.leaves = _leaves(features, "")
            self.splits = {s["name"]: self._split(s) for s in self.info.get("splits", [])}
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as err:
            raise RldsError(
                directory,
                f"dataset_info.json / features.json malformed: {type(err).__name__} {err}",
            ) from None

    def _split(self, info: dict) -> Split:
        lengths = [int(n) for n in info.get("shardLengths", [])]
        if not lengths:
            raise RldsError(
                self.directory / "dataset_info.json",
                f"split {info['name']!r} declares no shards (shardLengths)",
            )
        template = info.get("filepathTemplate", "{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}")
        paths = [  # the name, split and template come from the file: each shard stays inside
            contained(
                self.directory,
                template.format(
                    DATASET=self.name,
                    SPLIT=info["name"],
                    FILEFORMAT=self.info.get("fileFormat", "tfrecord"),
                    SHARD_X_OF_Y=f"{i:05d}-of-{len(lengths):05d}",
                    SHARD_INDEX=f"{i:05d}",
                    NUM_SHARDS=f"{len(lengths):05d}",
                ),
                source=self.directory / "dataset_info.json",
                field=f"splits[{info['name']!r}].filepathTemplate",
            )
            for i in range(len(lengths))
        ]
        return Split(
            info["name"],
            tuple(p for p in paths if p.exists()),
            tuple(p for p in paths if not p.exists()),
            sum(lengths),
            dict(zip(paths, lengths, strict=True)),
        )

    def episodes(self, split: str) -> Iterator[RldsEpisode | RldsError]:
        """Every episode of a split in shard and record order, or an RldsError in place of
        what could not be read (a missing shard, a bad record, a malformed episode)."""
        if split not in self.splits:
            raise RldsError(self.directory, f"no split {split!r}; declared: {list(self.splits)}")
        info = self.splits[split]
        for path in info.missing:
            yield missing_shard_error(path, split)
        for shard in info.shards:
            yield from self.shard_episodes(split, shard)

    def shard_paths(self) -> list[Path]:
        """Every declared shard of every split, present or not."""
        return [p for s in self.splits.values() for p in (*s.shards, *s.missing)]

    def split_of(self, shard: Path) -> str:
        for split in self.splits.values():
            if shard in split.shards or shard in split.missing:
                return split.name
        raise RldsError(shard, f"not a shard declared in {self.directory / 'dataset_info.json'}")

    def image_formats(self) -> dict[str, str]:
        return {leaf.key: leaf.encoding for leaf in self.leaves if leaf.kind == "image"}

    def shard_episodes(self, split: str, shard: Path) -> Iterator[RldsEpisode | RldsError]:
        """The episodes of one shard file (an engine's unit of work); a shard that holds
        fewer or more records than ``dataset_info.json`` declares gives an error too."""
        records, ended = 0, False
        for record in read_records(shard):
            records += 1
            if isinstance(record, RecordError):
                ended = record.fatal  # the shard's end is reported with its reason
                yield RldsError(shard, record.detail, offset=record.offset)
                continue
            try:
                episode = self._episode(split, shard, record)
            except (ExampleError, RldsError) as err:
                message = err.detail if isinstance(err, RldsError) else str(err)
                yield RldsError(shard, message, offset=record.offset, key=getattr(err, "key", ""))
            except Exception as err:  # noqa: BLE001 - one odd record costs that episode only
                yield RldsError(shard, f"{type(err).__name__}: {err}", offset=record.offset)
            else:
                yield episode
        declared = self.splits[split].lengths.get(shard) if split in self.splits else None
        if declared is not None and records != declared and not ended:
            yield RldsError(
                shard, f"dataset_info.json declares {declared} episodes, {records} records read"
            )

    def _episode(self, split: str, shard: Path, record: Record) -> RldsEpisode:
        raw = parse_example(record.data)
        steps, metadata, lengths = {}, {}, {}
        for leaf in self.leaves:
            if leaf.key not in raw:
                raise RldsError(shard, "feature declared in features.json is absent", key=leaf.key)
            value, count = _decode(leaf, raw[leaf.key])
            if leaf.per_step:
                steps[leaf.key.removeprefix("steps/")] = value
                lengths[leaf.key] = count
            else:
                metadata[leaf.key] = value[0] if count == 1 else value
        if len(set(lengths.values())) > 1:
            first = next(iter(lengths))
            odd = next(k for k, v in lengths.items() if v != lengths[first])
            raise RldsError(
                shard, f"{lengths[odd]} steps where {first} has {lengths[first]}", key=odd
            )
        num_steps = next(iter(lengths.values())) if lengths else 0
        return RldsEpisode(split, shard, record.offset, record.index, num_steps, steps, metadata)


def missing_shard_error(path: Path, split: str) -> RldsError:
    return RldsError(path, f"shard of split {split!r} is declared in dataset_info.json but missing")


def is_tfds_directory(path: Path) -> bool:
    return (
        path.is_dir()
        and (path / "dataset_info.json").exists()
        and (path / "features.json").exists()
    )


def _decode(leaf: Leaf, value) -> tuple[object, int]:
    """A leaf's raw feature value as (decoded value, number of items)."""
    if leaf.kind == "image":
        return list(value), len(value)
    if leaf.kind == "text" or leaf.dtype == "string":
        return [v.decode("utf-8") for v in value], len(value)
    size = math.prod(leaf.shape)
    dtype = _DTYPES.get(leaf.dtype)
    if dtype is None:
        raise RldsError("features.json", f"unsupported dtype {leaf.dtype}", key=leaf.key)
    if leaf.encoding in ("bytes", "zlib"):  # raw little-endian tensors, one bytes per item
        blobs = [zlib.decompress(v) if leaf.encoding == "zlib" else v for v in value]
        array = np.frombuffer(b"".join(blobs), dtype=np.dtype(dtype).newbyteorder("<"))
    else:
        array = np.asarray(value).astype(dtype)
    if size and array.size % size:
        raise RldsError(
            "record", f"{array.size} values do not split into items of {leaf.shape}", key=leaf.key
        )
    count = array.size // size if size else 0
    return array.reshape((count, *leaf.shape)), count
