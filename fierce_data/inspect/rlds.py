"""RLDS / TFDS directories, read with :class:`fierce_data.ingest.rlds.RldsDataset`.

Episode counts per split come from ``dataset_info.json`` (``shardLengths``), feature kinds,
shapes, dtypes, encodings and descriptions from ``features.json``. TFRecord shards have no index
and no step counts, so the sample is read: the first N episodes of the dataset and the first
episode of N shards spread over all of them. Steps are counted exactly where the sample holds
every declared episode; otherwise the report gives the sampled episodes' lengths.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np

from ..ingest.rlds import RldsDataset, RldsEpisode, RldsError
from .fields import FieldCollector, decoded_size
from .report import EpisodesReport, ImageReport, InputReport, StreamReport


def inspect_rlds(directory: Path, sample: int) -> InputReport:
    """The report of one TFDS dataset directory; RldsError if it cannot be opened."""
    dataset = RldsDataset(directory)
    declared = {name: split.declared_episodes for name, split in dataset.splits.items()}
    report = InputReport(
        path=str(directory),
        kind="rlds",
        version=str(dataset.info.get("version", "")),
        messages=None,
        start_ns=None,
        end_ns=None,
        duration_s=None,
        sample=sample,
        read="dataset_info.json, features.json and the sampled episodes' records",
    )
    for split in dataset.splits.values():
        for path in split.missing:
            report.problems.append(f"split {split.name}: declared shard {path.name} is missing")
    missing = len(report.problems)
    episodes = _sample(dataset, sample, report.problems)
    everything = sum(declared.values())
    present = sum(s.lengths[p] for s in dataset.splits.values() for p in s.shards)
    complete = len(episodes) == present and len(report.problems) == missing
    lengths = [e.num_steps for e in episodes]
    steps = sum(lengths) if complete else None
    report.messages = steps
    report.episodes = EpisodesReport(
        count=everything,
        steps=steps,
        length_min=min(lengths) if lengths else None,
        length_max=max(lengths) if lengths else None,
        length_mean=float(np.mean(lengths)) if lengths else None,
        lengths_from="every episode" if complete else f"sample ({len(episodes)} episodes read)",
        splits=declared,
        sampled=len(episodes),
    )
    if not complete:
        report.notes.append(
            "TFRecord shards declare episodes, not steps: the step count needs every episode "
            f"read (--sample {present} or more)"
        )
    elif present != everything:
        report.notes.append(f"steps of the {present} episodes whose shards are present")
    descriptions = _descriptions(directory)
    for leaf in dataset.leaves:
        name = leaf.key.removeprefix("steps/") if leaf.per_step else leaf.key
        stream = StreamReport(
            name=name,
            type=f"{leaf.kind} {leaf.dtype}" if leaf.kind != "text" else "text",
            count=steps if leaf.per_step else everything,
            description=descriptions.get(leaf.key, ""),
        )
        if not leaf.per_step:
            stream.notes.append("one value per episode")
        _describe(stream, leaf, episodes)
        report.streams.append(stream)
    return report


def _sample(dataset: RldsDataset, sample: int, problems: list[str]) -> list[RldsEpisode]:
    """The first ``sample`` episodes and the first of ``sample`` shards spread over all."""
    shards = [(s.name, shard) for s in dataset.splits.values() for shard in s.shards]
    read: dict[tuple[Path, int], RldsEpisode] = {}

    def take(split: str, shard: Path, count: int) -> int:
        taken = 0
        for item in itertools.islice(dataset.shard_episodes(split, shard), count):
            taken += 1
            if isinstance(item, RldsError):
                problems.append(str(item))
            else:
                read.setdefault((item.shard, item.index), item)
        return taken

    wanted = sample
    for split, shard in shards:
        if wanted <= 0:
            break
        wanted -= take(split, shard, wanted)
    if shards:
        spread = np.unique(np.linspace(0, len(shards) - 1, min(sample, len(shards))).round())
        for number in spread.astype(int):
            split, shard = shards[number]
            if (shard, 0) not in read:
                take(split, shard, 1)
    return [read[key] for key in sorted(read, key=lambda k: (str(k[0]), k[1]))]


def _describe(stream: StreamReport, leaf, episodes: list[RldsEpisode]) -> None:
    collector = FieldCollector()
    frames: list[bytes] = []
    for episode in episodes:
        key = leaf.key.removeprefix("steps/")
        value = episode.steps.get(key) if leaf.per_step else episode.metadata.get(leaf.key)
        if value is None:
            continue
        stream.sampled += episode.num_steps if leaf.per_step else 1
        if leaf.kind == "image":
            frames += list(value[:1])
        elif leaf.kind == "text" or leaf.dtype == "string":
            for text in value if isinstance(value, list) else [value]:
                collector.add_text("", str(text))
        else:
            array = np.asarray(value)
            collector.add_steps("", array if leaf.per_step else array[None])
    stream.fields, stream.texts = collector.reports()
    for report in stream.fields:  # the declared shape, whatever the sample held
        report.shape = list(leaf.shape)
    if leaf.kind == "image":
        height, width, *channels = (*leaf.shape, None, None, None)[:3]
        image = ImageReport("", leaf.encoding, width, height, channels[0], source="metadata")
        sizes = {decoded_size(frame) for frame in frames[:1] + frames[-1:]}
        if sizes and None not in sizes:
            image.width, image.height, image.channels = next(iter(sizes))
            image.fixed, image.source = len(sizes) == 1, "sample"
        elif frames:
            stream.notes.append("a sampled frame does not decode")
        stream.images.append(image)


def _descriptions(directory: Path) -> dict[str, str]:
    """Each feature's ``description`` in features.json, by its flattened key."""
    try:
        features = json.loads((directory / "features.json").read_text())
    except (OSError, ValueError):
        return {}
    found: dict[str, str] = {}

    def walk(node: dict, prefix: str) -> None:
        if not isinstance(node, dict):
            return
        if prefix and isinstance(node.get("description"), str):
            found[prefix] = node["description"]
        if "featuresDict" in node:
            for name, child in node["featuresDict"].get("features", {}).items():
                walk(child, f"{prefix}/{name}" if prefix else name)
        elif "sequence" in node:
            walk(node["sequence"].get("feature", {}), prefix)

    walk(features, "")
    return found
