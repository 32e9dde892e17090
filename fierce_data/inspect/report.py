"""What ``fierce inspect`` finds in one input, as plain dataclasses; ``to_dict`` gives JSON.

One :class:`InputReport` per log or dataset, holding one :class:`StreamReport` per topic (robot
logs) or per feature (RLDS, LeRobot). Counts, times and rates come from the input's index or
metadata; everything read out of message contents (fields, shapes, names, value ranges, header
stamps, image sizes) comes from the decoded sample, whose size each report states.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field


@dataclass
class Rate:
    """The spacing of a stream's record times (every message of the index, not a sample)."""

    rate_hz: float | None  # 1 / the median interval
    median_interval_ms: float
    jitter_ms: float  # 1.4826 x the intervals' median absolute deviation (a robust std)
    min_interval_ms: float  # the shortest interval
    max_interval_ms: float  # the longest gap


@dataclass
class HeaderTiming:
    """How ``header.stamp`` relates to the record (log) time, over the sampled messages."""

    sampled: int  # sampled messages with a header
    unstamped: int  # of them, with header.stamp 0
    offset_ms: float | None  # median of header - record
    skew_ms: float | None  # change of header - record from the log's start to its end
    monotonic: bool | None  # header stamps never step back between sampled messages
    backward_steps: int
    frame_id: str  # of the first sampled message


@dataclass
class FieldReport:
    """One numeric field, by the path a source config names it with."""

    path: str  # "" is the whole value (a dataset feature)
    dtype: str
    shape: list[int]  # of the value at ``path``, in the first sampled message or step
    fixed: bool  # the same shape in every sampled message
    names: list[str] | None = None  # per element, where the data names them
    names_field: str | None = None  # the field that holds the names (JointState.name)
    within: str | None = None  # a field of every element of this sequence (points)
    min: float | None = None  # over the sampled values
    max: float | None = None
    element_min: list[float] | None = None  # per element, where the shape is fixed
    element_max: list[float] | None = None
    non_finite: int = 0  # NaN or infinite sampled values


@dataclass
class ImageReport:
    """Frames: their encoding and size (from the sampled frames, or declared metadata)."""

    path: str
    encoding: str  # jpeg, png, rgb8, ..., or a video codec
    width: int | None
    height: int | None
    channels: int | None = None
    fixed: bool = True  # one size in every sampled frame
    source: str = "sample"  # sample, metadata (info.json / features.json) or video file


@dataclass
class TextReport:
    """A text field: a few distinct sampled values."""

    path: str
    examples: list[str]
    distinct: int  # distinct values in the sample


@dataclass
class StreamReport:
    """A topic of a robot log, or a feature of a dataset."""

    name: str
    type: str  # message type, or the feature's kind and dtype
    count: int | None  # messages (steps, episodes for episode-level features)
    start_ns: int | None = None
    end_ns: int | None = None
    duration_s: float | None = None
    rate: Rate | None = None
    header: HeaderTiming | None = None
    fields: list[FieldReport] = field(default_factory=list)
    images: list[ImageReport] = field(default_factory=list)
    texts: list[TextReport] = field(default_factory=list)
    sampled: int = 0  # messages (or steps) decoded for fields, ranges and stamps
    description: str = ""  # what the dataset says the feature is
    notes: list[str] = field(default_factory=list)


@dataclass
class EpisodesReport:
    """Episodes of a step-synchronous dataset, from its metadata (lengths from the sample
    where the metadata has none)."""

    count: int
    steps: int | None  # None where not every episode was read and none declares its length
    length_min: int | None
    length_max: int | None
    length_mean: float | None
    lengths_from: str  # metadata, or sample (N episodes read)
    splits: dict[str, int] = field(default_factory=dict)
    fps: float | None = None
    tasks: list[str] = field(default_factory=list)  # the first few distinct
    task_count: int | None = None
    sampled: int = 0  # episodes read for fields and ranges


@dataclass
class InputReport:
    """Everything found in one input."""

    path: str
    kind: str  # ros1, ros2-sqlite3, ros2-mcap, mcap, rlds, lerobot
    version: str  # bag / dataset version where the input states one
    messages: int | None  # every message of the log (steps of a dataset)
    start_ns: int | None
    end_ns: int | None
    duration_s: float | None
    sample: int  # N: the first N and N spread over the input decoded per stream
    streams: list[StreamReport] = field(default_factory=list)
    episodes: EpisodesReport | None = None
    read: str = ""  # what was read for counts and times
    notes: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)  # damage found in what was read

    def stream(self, name: str) -> StreamReport:
        """The stream (topic or feature) called ``name``; KeyError if there is none."""
        for stream in self.streams:
            if stream.name == name:
                return stream
        raise KeyError(name)

    def to_dict(self) -> dict:
        """The report as JSON-ready data (NaN and infinities as null)."""
        return _finite(dataclasses.asdict(self))


def _finite(value):
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value
