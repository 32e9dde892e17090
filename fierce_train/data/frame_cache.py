"""Decoded frames of a sample directory, decoded once and kept beside the shards.

The training loader decodes each distinct JPEG of a row group once per epoch
(:func:`decode_frames`); over epochs that decode is most of an epoch's work. ``fierce train
cache SAMPLES --frame-size S`` (:func:`build_frame_cache`) writes every row group's decoded
frames at one frame size into ``SAMPLES/frame_cache/<S>px/``:

* ``<split>/<shard>.npy`` - uint8 ``(K, 3, S, S)``: each row group's distinct frames in the
  order the loader decodes them, then one frame of zeros (null frames and window padding);
* ``<split>/<shard>.npz`` - per row group ``g``: ``g<g>_counts`` (frames per window),
  ``g<g>_window`` and ``g<g>_future`` (each frame's index into the group's images),
  ``g<g>_stored`` (the frame is not null) and ``g<g>_bad`` (stored but does not decode); and
  ``offsets``, where each group's images start;
* ``manifest.json`` - the frame size, the decoder's version, the sha256 of every shard the
  cache was built from, and every file of the cache with its size and sha256
  (``fierce_data.dataset.verify`` checks them as it checks a dataset).

A :class:`SampleStream <fierce_train.data.datasets.SampleStream>` uses the cache of its frame
size when every shard it reads has the sha256 the cache was built from (a relabelled
directory's stale cache is not used) and the cache's own files match its manifest; the samples
are the same with and without it (``test_train_data.py``).
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from fierce_data.dataset.shards import MANIFEST, atomic_write_json, removed_on_failure
from fierce_data.dataset.verify import VerifyError, ensure_verified, mark_verified
from fierce_data.errors import FierceError
from fierce_data.hashing import sha256_file
from fierce_data.label.manifest import read_sample_manifest

CACHE_DIR = "frame_cache"
DECODER = "cv2.imdecode-rgb-area-down-linear-up-v1"  # what decode_image does; bump on change


class FrameCacheError(FierceError, ValueError):
    """A frame cache that is absent, stale or damaged for what a stream reads."""


def decode_image(data: bytes, size: int | None) -> np.ndarray | None:
    """An encoded frame (JPEG / PNG) as RGB uint8 (size, size, 3); ``size`` None keeps the
    stored size. None when the bytes do not decode."""
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        return None
    image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    if size is not None and image.shape[:2] != (size, size):
        shrink = image.shape[0] > size and image.shape[1] > size
        interpolation = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
        image = cv2.resize(image, (size, size), interpolation=interpolation)
    return image


def list_lengths(array: pa.Array) -> tuple[np.ndarray, np.ndarray]:
    """Per entry of a list array: its length (0 when null) and whether it is null."""
    lengths = pc.list_value_length(array)
    null = lengths.is_null().to_numpy(zero_copy_only=False)
    return lengths.fill_null(0).to_numpy(zero_copy_only=False).astype(np.int64), null


def starts_of(lengths: np.ndarray) -> np.ndarray:
    """Where each of consecutive runs of ``lengths`` starts."""
    return np.cumsum(lengths, dtype=np.int64) - lengths


@dataclass(frozen=True)
class RowFrames:
    """The frames of n sample rows: ``images`` (K + 1, 3, S, S) uint8, the last all zeros;
    per window frame (``counts`` per row, flattened) and then per row's future frame: its
    index into ``images`` (the zeros where null), whether it is stored, whether it is stored
    but does not decode."""

    images: np.ndarray
    counts: np.ndarray  # (n,)
    window: np.ndarray  # (counts.sum(),)
    future: np.ndarray  # (n,)
    stored: np.ndarray  # (counts.sum() + n,) window frames, then future frames
    bad: np.ndarray  # (counts.sum() + n,)

    def take(self, rows: np.ndarray) -> RowFrames:
        """The frames of ``rows`` (positions among these rows), sharing ``images``."""
        counts = self.counts[rows]
        flat = np.repeat(starts_of(self.counts)[rows] - starts_of(counts), counts)
        flat += np.arange(int(counts.sum()))
        refs = np.concatenate([flat, len(self.window) + rows])
        return RowFrames(
            self.images,
            counts,
            self.window[flat],
            self.future[rows],
            self.stored[refs],
            self.bad[refs],
        )


def decode_frames(window: pa.Array, future: pa.Array, size: int) -> RowFrames:
    """The window frame lists and future frames of sample rows, each distinct encoded frame
    decoded once (consecutive windows share most of theirs)."""
    counts, _ = list_lengths(window)
    flat = pc.list_flatten(window)
    encoded = pc.dictionary_encode(pa.concat_arrays([flat, future]))
    images = np.zeros((len(encoded.dictionary) + 1, size, size, 3), np.uint8)
    undecodable = np.zeros(len(images), bool)
    for k, data in enumerate(encoded.dictionary.to_pylist()):
        image = decode_image(data, size)
        if image is None:
            undecodable[k] = True
        else:
            images[k] = image
    index = encoded.indices.fill_null(len(images) - 1).to_numpy(zero_copy_only=False)
    index = index.astype(np.int64)
    stored = ~encoded.indices.is_null().to_numpy(zero_copy_only=False)
    return RowFrames(
        np.ascontiguousarray(images.transpose(0, 3, 1, 2)),
        counts,
        index[: len(flat)],
        index[len(flat) :],
        stored,
        undecodable[index] & stored,
    )


def cache_dir(samples: Path, frame_size: int) -> Path:
    return Path(samples) / CACHE_DIR / f"{int(frame_size)}px"


def build_frame_cache(
    samples: Path, frame_size: int, progress: Callable[[int, int], None] | None = None
) -> Path:
    """Decode every row group of every sample shard of ``samples`` at ``frame_size`` into its
    frame cache (module docstring), replacing one that is there; returns its directory."""
    samples = Path(samples)
    shards = [  # the sample manifest's reader verifies the directory first
        (entry["path"], entry["sha256"])
        for entry in read_sample_manifest(samples).get("files", [])
        if entry.get("table") == "sample"
    ]
    target = cache_dir(samples, frame_size)
    work = target.with_name(target.name + ".partial")
    shutil.rmtree(work, ignore_errors=True)
    with removed_on_failure(target, work):  # a failure leaves no partial cache behind
        _write_frame_cache(samples, shards, frame_size, work, progress)
        shutil.rmtree(target, ignore_errors=True)
        work.rename(target)
    mark_verified(target)
    return target


def _write_frame_cache(
    samples: Path,
    shards: list[tuple[str, str]],
    frame_size: int,
    work: Path,
    progress: Callable[[int, int], None] | None,
) -> None:
    """The frame cache's files and manifest, into the directory ``work``."""
    files = []
    for done, (relative, _) in enumerate(shards, 1):
        stem = work / Path(relative).with_suffix("")
        stem.parent.mkdir(parents=True, exist_ok=True)
        groups, index, offset = [], {}, 0
        with pq.ParquetFile(samples / relative) as shard:
            for g in range(shard.num_row_groups):
                table = shard.read_row_group(g, columns=["frames", "future_frame"])
                frames = decode_frames(
                    table.column("frames").combine_chunks(),
                    table.column("future_frame").combine_chunks(),
                    frame_size,
                )
                groups.append(frames.images)
                for name in ("counts", "window", "future", "stored", "bad"):
                    index[f"g{g}_{name}"] = getattr(frames, name)
                offset += len(frames.images)
                index.setdefault("offsets", [0]).append(offset)
        images, arrays = stem.with_suffix(".npy"), stem.with_suffix(".npz")
        with removed_on_failure(images, images):  # names the file a full disk stopped
            np.save(images, np.concatenate(groups))
        with removed_on_failure(arrays, arrays):
            np.savez(arrays, **{k: np.asarray(v) for k, v in index.items()})
        files += [stem.with_suffix(".npy"), stem.with_suffix(".npz")]
        if progress is not None:
            progress(done, len(shards))
    manifest = {
        "table": "frame_cache",
        "frame_size": int(frame_size),
        "decoder": DECODER,
        "shards": dict(shards),
        "files": [
            {"path": str(f.relative_to(work)), "bytes": f.stat().st_size, "sha256": sha256_file(f)}
            for f in files
        ],
    }
    atomic_write_json(work / MANIFEST, manifest)


class FrameCache:
    """An opened frame cache, checked against the shards a stream reads (:meth:`open`)."""

    def __init__(self, root: Path, samples: Path):
        self.root, self.samples = root, samples
        self._open: dict[str, tuple[np.ndarray, object]] = {}

    @classmethod
    def open(cls, samples: Path, frame_size: int, files: list[Path]) -> FrameCache:
        """The cache of ``frame_size`` for the shards ``files``; FrameCacheError saying why it
        cannot serve them (absent, another decoder, built from other bytes, damaged)."""
        samples = Path(samples)
        root = cache_dir(samples, frame_size)
        try:
            manifest = json.loads((root / MANIFEST).read_text())
        except FileNotFoundError:
            raise FrameCacheError(f"{root}: no frame cache of {frame_size} px") from None
        except (OSError, ValueError) as err:
            raise FrameCacheError(f"{root}/{MANIFEST}: unreadable: {err}") from None
        if manifest.get("decoder") != DECODER or manifest.get("frame_size") != frame_size:
            raise FrameCacheError(
                f"{root}: built by decoder {manifest.get('decoder')!r} at "
                f"{manifest.get('frame_size')} px, not {DECODER!r} at {frame_size} px"
            )
        listed = {e["path"]: e["sha256"] for e in read_sample_manifest(samples)["files"]}
        for path in files:
            relative = str(path.relative_to(samples))
            if manifest.get("shards", {}).get(relative) != listed.get(relative):
                raise FrameCacheError(
                    f"{root}: built from other bytes of {relative} (stale: the samples were "
                    "written again); rebuild it with fierce train cache"
                )
        try:
            ensure_verified(root)
        except VerifyError as err:
            raise FrameCacheError(str(err)) from None
        return cls(root, samples)

    def frames(self, shard: Path, group: int) -> RowFrames:
        """Every row's frames of row group ``group`` of ``shard``."""
        key = str(shard.relative_to(self.samples).with_suffix(""))
        if key not in self._open:  # opened in each process that reads
            images = np.load(self.root / f"{key}.npy", mmap_mode="r")
            with np.load(self.root / f"{key}.npz") as index:
                self._open[key] = (images, dict(index))
        images, index = self._open[key]
        offsets = index["offsets"]
        parts = (
            index[f"g{group}_{name}"] for name in ("counts", "window", "future", "stored", "bad")
        )
        return RowFrames(images[offsets[group] : offsets[group + 1]], *parts)

    def __getstate__(self) -> dict:
        return {"root": self.root, "samples": self.samples, "_open": {}}
