"""Ground-truth Robometer-style corpora for the tests, made from restored fierce datasets.

A corpus video is a parent episode's camera frames as the corpus would publish them: cropped
about the centre, resized, re-timed to the corpus's own frame rate (each corpus frame shows
the parent frame presented at that time, or a uniform subsample of the episode as robometer's
LeRobot upload takes it) and re-encoded with H.264. The parent step that every corpus frame
shows is kept as the truth.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from fierce_data.dataset.shards import episode_steps
from fierce_data.dataset.verify import read_manifest


@dataclass
class ParentVideo:
    parent_id: str
    split: str
    task: str
    view: str
    frames: list[np.ndarray]  # RGB
    timestamps_ns: np.ndarray


def parent_videos(dataset: Path, view: str) -> dict[str, ParentVideo]:
    """Every parent's decoded frames of one camera view, by parent id."""
    manifest = read_manifest(dataset)
    out: dict[str, ParentVideo] = {}
    for split in sorted(manifest["counts"]["by_split"]):
        episodes = pq.read_table(dataset / split / "episodes.parquet").to_pylist()
        tasks = {e["parent_id"]: e["task"] for e in episodes}
        for parent_id, steps in episode_steps(dataset, split):
            frames = [
                cv2.cvtColor(
                    cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB
                )
                for b in steps[f"camera_{view}"].to_list()
            ]
            out[parent_id] = ParentVideo(
                parent_id, split, tasks[parent_id], view, frames, steps["timestamp_ns"].to_numpy()
            )
    return out


def center_crop(frame: np.ndarray, keep: float, size: tuple[int, int] | None = None) -> np.ndarray:
    """The centre of a frame keeping ``keep`` of each side, resized to ``size`` (w, h) or
    back to the frame's size."""
    h, w = frame.shape[:2]
    ch, cw = round(h * keep), round(w * keep)
    y, x = (h - ch) // 2, (w - cw) // 2
    return cv2.resize(frame[y : y + ch, x : x + cw], size or (w, h), interpolation=cv2.INTER_AREA)


def retime(num_steps: int, parent_hz: float, fps: float) -> np.ndarray:
    """The parent step shown by each frame of a re-encode at ``fps`` (as presented: the
    latest step at or before the frame's time)."""
    count = int(np.floor((num_steps / parent_hz) * fps + 1e-9))
    times = np.arange(count) / fps
    return np.minimum(np.floor(times * parent_hz + 1e-9).astype(int), num_steps - 1)


def subsample(num_steps: int, frames: int) -> np.ndarray:
    """Robometer's upload: ``frames`` indices spread uniformly over the episode."""
    if frames >= num_steps:
        return np.arange(num_steps)
    return np.round(np.arange(frames) * (num_steps - 1) / (frames - 1)).astype(int)


def corpus_frames(
    parent: ParentVideo, truth: np.ndarray, keep: float = 0.9, size: tuple[int, int] | None = None
) -> list[np.ndarray]:
    return [center_crop(parent.frames[i], keep, size) for i in truth]


def encode_mp4(frames: list[np.ndarray], fps: float, path: Path, crf: int = 23) -> Path:
    """H.264 (yuv420p) MP4 at ``fps``; frame i is presented at i / fps."""
    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    height, width = frames[0].shape[:2]
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1000))
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        stream.options = {"crf": str(crf)}
        for frame in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return path


def write_metadata(path: Path, rows: list[dict]) -> Path:
    """An RBM-1M metadata table; every column as given (strings stay strings)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    columns = sorted({k for r in rows for k in r})
    pq.write_table(pa.table({c: [r.get(c) for r in rows] for c in columns}), path)
    return path


@dataclass(frozen=True)
class Variant:
    """How a corpus publishes its parents' frames."""

    name: str
    fps: float  # the video's frame rate
    frames: str | int  # "retime" (to ``fps``) or a number of frames spread over the episode
    keep: float = 0.9  # centre crop
    size: tuple[int, int] | None = None  # (w, h) resize
    rewound: bool = False  # plays the episode forward, then back to its start
    mirrored: bool = False  # flipped left-right
    wrong_task: bool = False  # labelled with another parent's instruction (or a foreign one)


FOREIGN_TASK = "fold the towel in half"


def shown_steps(variant: Variant, num_steps: int, parent_hz: float) -> np.ndarray:
    """The parent step each frame of a variant's video shows."""
    if variant.frames == "retime":
        shown = retime(num_steps, parent_hz, variant.fps)
    else:
        shown = subsample(num_steps, variant.frames)
    return np.concatenate([shown, shown[-2::-1]]) if variant.rewound else shown


def ground_truth_corpus(root, parents, variants, parent_hz, data_source):
    """An RBM-1M corpus of every parent in every :class:`Variant`; returns (root, truth) with
    truth trajectory id -> (parent id, parent step per frame)."""
    rows, truth = [], {}
    for variant in variants:
        for number, parent in enumerate(parents):
            shown = shown_steps(variant, len(parent.frames), parent_hz)
            trajectory_id = f"{variant.name}-{number:02d}"
            video = f"videos/{trajectory_id}.mp4"
            frames = corpus_frames(parent, shown, variant.keep, variant.size)
            if variant.mirrored:
                frames = [np.ascontiguousarray(f[:, ::-1]) for f in frames]
            encode_mp4(frames, variant.fps, root / "train" / video)
            truth[trajectory_id] = (parent.parent_id, shown)
            task = parent.task
            if variant.wrong_task:
                others = [p.task for p in parents if p.task != parent.task]
                task = others[number % len(others)] if others else FOREIGN_TASK
            rows.append(
                {
                    "id": trajectory_id,
                    "task": task,
                    "data_source": data_source,
                    "quality_label": "successful",
                    "partial_success": "1.0",
                    "is_robot": "true",
                    "file_name": video,
                }
            )
    write_metadata(root / "train" / "metadata.parquet", rows)
    return root, truth


def match_accuracy(records, truth) -> dict:
    """Parent accuracy over all trajectories, and frame accuracy (exact step, mean |step
    error|) over the accepted ones."""
    right, exact, errors = 0, [], []
    for record in records:
        parent_id, shown = truth[record.trajectory_id]
        if record.accepted and record.parent_id == parent_id:
            right += 1
            exact.append(float(np.mean(record.frame_steps == shown)))
            errors.append(float(np.mean(np.abs(record.frame_steps - shown))))
    return {
        "parent_accuracy": right / len(records),
        "frame_exact": float(np.mean(exact)) if exact else 0.0,
        "mean_step_error": float(np.mean(errors)) if errors else float("inf"),
    }
