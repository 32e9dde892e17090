"""LeRobot v2.0 / v2.1 / v3.0 roots, read with ``fierce_data.ingest.lerobot.LeRobotDatasetDir``.

Counts come from the metadata: ``meta/info.json`` (features with dtype, shape and ``names``,
fps, totals, splits) and the episode index (``meta/episodes/*.parquet`` in v3.0,
``meta/episodes.jsonl`` in v2.x: each episode's length, tasks and files). The sample is N
episodes at the start and N spread over the dataset, of which only the numeric columns are
read from the data Parquet files (values, ranges, the ``timestamp`` spacing); video sizes come
from ``info.json`` and the first sampled episode's video stream header, image features from
their first sampled frame.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from ..ingest.lerobot import EpisodeEntry, LeRobotDatasetDir, LeRobotError, feature_names
from ..ingest.ros_streams import CompressedFrame
from ..restore.images import ImageError, compressed_format
from .fields import FieldCollector, decoded_size
from .report import EpisodesReport, ImageReport, InputReport, StreamReport
from .timing import interval_rate

FRAMES = ("video", "image")
TASK_EXAMPLES = 3


def inspect_lerobot(root: Path, sample: int) -> InputReport:
    """The report of one LeRobot dataset root; LeRobotError if it cannot be opened."""
    dataset = LeRobotDatasetDir(root)
    info, entries = dataset.info, dataset.episodes
    lengths = [entry.length for entry in entries]
    steps = sum(lengths)
    duration = steps / dataset.fps if dataset.fps else None
    report = InputReport(
        path=str(root),
        kind="lerobot",
        version=str(dataset.version),
        messages=steps,
        start_ns=None,
        end_ns=None,
        duration_s=duration,
        sample=sample,
        read="meta/info.json, the episode index and the sampled episodes' numeric columns",
    )
    for key, count in (("total_frames", steps), ("total_episodes", len(entries))):
        if key in info and int(info[key]) != count:
            report.problems.append(
                f"info.json {key} is {info[key]}, the episode index holds {count}"
            )
    tasks = list(dict.fromkeys(task for entry in entries for task in entry.tasks))
    picked = _pick(entries, sample)
    report.episodes = EpisodesReport(
        count=len(entries),
        steps=steps,
        length_min=min(lengths) if lengths else None,
        length_max=max(lengths) if lengths else None,
        length_mean=float(np.mean(lengths)) if lengths else None,
        lengths_from="metadata",
        splits=_splits(info.get("splits")),
        fps=dataset.fps,
        tasks=tasks[:TASK_EXAMPLES],
        task_count=len(tasks),
        sampled=len(picked),
    )
    columns = _columns(dataset, picked, report.problems)
    rate = None
    if timestamps := columns.get("timestamp"):  # seconds, per sampled episode
        intervals = [np.diff(np.round(t * 1e9).astype(np.int64)) for t in timestamps.values()]
        rate = interval_rate(np.concatenate(intervals))
    for key, spec in dataset.features.items():
        stream = StreamReport(
            name=key,
            type=str(spec.get("dtype", "")),
            count=steps,
            duration_s=duration,
            rate=rate,
        )
        if spec.get("dtype") in FRAMES:
            stream.images.append(_frames(dataset, key, spec, picked, stream.notes))
        else:
            _describe(stream, spec, columns.get(key, {}))
        report.streams.append(stream)
    return report


def _pick(entries: list[EpisodeEntry], sample: int) -> list[EpisodeEntry]:
    """The first ``sample`` episodes and ``sample`` spread over the rest, in order."""
    if not entries:
        return []
    spread = np.linspace(0, len(entries) - 1, min(sample, len(entries))).round().astype(int)
    chosen = sorted(set(range(min(sample, len(entries)))) | set(spread.tolist()))
    return [entries[i] for i in chosen]


def _columns(dataset: LeRobotDatasetDir, picked, problems) -> dict[str, dict[int, np.ndarray]]:
    """Per numeric feature, the sampled episodes' values (T, *shape) by episode index."""
    numeric = [
        key
        for key, spec in dataset.features.items()
        if spec.get("dtype") not in (*FRAMES, "string")
    ]
    by_file: dict[Path, list[int]] = {}
    for entry in picked:
        by_file.setdefault(entry.data_file, []).append(entry.index)
    out: dict[str, dict[int, np.ndarray]] = {}
    for data_file, indices in sorted(by_file.items()):
        try:
            present = set(pq.read_schema(data_file).names)
            keep = [k for k in numeric if k in present]
            table = pq.read_table(data_file, columns=sorted({*keep, "episode_index"}))
            table = table.filter(pc.is_in(table.column("episode_index"), pa.array(indices)))
        except (OSError, pa.ArrowException) as err:
            problems.append(f"{data_file}: unreadable data file: {err}")
            continue
        episode_of = table.column("episode_index").to_numpy()
        for key in keep:
            values = _array(table.column(key))
            for index in indices:
                rows = values[episode_of == index]
                if len(rows):
                    out.setdefault(key, {})[index] = rows
    return out


def _array(column: pa.ChunkedArray) -> np.ndarray:
    column = column.combine_chunks()
    if pa.types.is_fixed_size_list(column.type) or pa.types.is_list(column.type):
        return column.flatten().to_numpy(zero_copy_only=False).reshape(len(column), -1)
    return column.to_numpy(zero_copy_only=False)


def _describe(stream: StreamReport, spec: dict, values: dict[int, np.ndarray]) -> None:
    collector = FieldCollector()
    shape = [int(d) for d in spec.get("shape", [])]
    names = feature_names(spec)
    for rows in values.values():
        stream.sampled += len(rows)
        if rows.ndim == 2 and shape and rows.shape[1] == int(np.prod(shape)):
            rows = rows.reshape(len(rows), *shape)
        elif rows.ndim == 1 and shape == [1]:
            rows = rows[:, None]
        collector.add_steps("", rows, names if names and len(names) == rows[0].size else None)
    stream.fields, stream.texts = collector.reports()
    for report in stream.fields:
        report.shape = shape


def _frames(dataset, key: str, spec: dict, picked, notes: list[str]) -> ImageReport:
    """A camera feature's encoding and size: info.json, then what the sample shows."""
    shape = [int(d) for d in spec.get("shape", [])]
    height, width, channels = (*shape, None, None, None)[:3]
    video = spec.get("info", {}) or {}
    if spec["dtype"] == "video":
        codec = str(video.get("video.codec", "video"))
        encoding = f"{codec} {video['video.pix_fmt']}" if "video.pix_fmt" in video else codec
        image = ImageReport(
            "",
            encoding,
            int(video.get("video.width", width or 0)) or None,
            int(video.get("video.height", height or 0)) or None,
            int(video.get("video.channels", channels or 0)) or None,
            source="metadata",
        )
        if picked and key in picked[0].videos:
            _probe(image, picked[0].videos[key][0], notes)
        return image
    image = ImageReport("", "image", width, height, channels, source="metadata")
    if picked:
        _first_image(image, key, picked[0], notes)
    return image


def _probe(image: ImageReport, path: Path, notes: list[str]) -> None:
    """The frame size a video file's stream header states (nothing is decoded)."""
    import av  # only LeRobot datasets need it

    try:
        with av.open(str(path)) as container:
            context = container.streams.video[0].codec_context
            width, height = context.width, context.height
    except (av.error.FFmpegError, IndexError, OSError) as err:
        notes.append(f"{path}: video stream unreadable: {err}")
        return
    if (width, height) != (image.width, image.height):
        declared = f"{image.width}x{image.height}"
        notes.append(f"{path.name} is {width}x{height}, info.json says {declared}")
    image.width, image.height, image.source = width, height, "video file"


def _first_image(image: ImageReport, key: str, entry: EpisodeEntry, notes: list[str]) -> None:
    try:
        table = pq.read_table(entry.data_file, columns=[key, "episode_index"])
        rows = table.filter(pc.equal(table.column("episode_index"), entry.index))
        data = rows.column(key).combine_chunks().field("bytes")[0].as_py() if len(rows) else None
    except (OSError, pa.ArrowException, KeyError, LeRobotError) as err:
        notes.append(f"{entry.data_file}: image feature unreadable: {err}")
        return
    if not data:
        notes.append("the first sampled frame holds no image bytes")
        return
    try:
        image.encoding = compressed_format(CompressedFrame("", data))
    except ImageError:
        image.encoding = "unknown"
    size = decoded_size(data)
    if size is None:
        notes.append("the first sampled frame does not decode")
        return
    image.width, image.height, image.channels = size
    image.source = "sample"


def _splits(splits) -> dict[str, int]:
    """Episodes per split from info.json's ``{"train": "0:3"}`` ranges."""
    out: dict[str, int] = {}
    for name, span in (splits or {}).items():
        try:
            start, stop = (int(v) for v in str(span).split(":"))
        except ValueError:
            continue
        out[str(name)] = stop - start
    return out
