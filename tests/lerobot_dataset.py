"""A small LeRobot dataset (three pushing episodes, one camera): in v3.0 written by lerobot's
own writer, in the v2.1 / v2.0 layout written here as lerobot documents it; and the source
config that reads it. For the LeRobot reader's tests and the mutation harness."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import yaml

FPS = 10
LENGTHS = (12, 20, 16)
TASKS = ("push the block left", "push the block right", "push the block left")


def frame_image(episode: int, frame: int) -> np.ndarray:
    """A smooth moving gradient (video codecs keep these close to the source)."""
    y, x = np.mgrid[0:48, 0:64]
    phase = frame / 5 + episode
    red = 127 + 100 * np.sin(x / 9 + phase)
    green = 127 + 100 * np.cos(y / 7 - phase)
    blue = np.full_like(red, 60 + 40 * episode)
    return np.stack([red, green, blue], axis=2).astype(np.uint8)


def frame_state(episode: int, frame: int) -> np.ndarray:
    return np.array([episode, frame / 10, -frame / 20], np.float32)


def frame_action(episode: int, frame: int) -> np.ndarray:
    return np.array([0.01 * frame, -0.02, 0.005 * episode, frame % 2], np.float32)


def write_lerobot_dataset(root: Path, camera: str = "video") -> Path:
    """Write the dataset at ``root`` (which must not exist) with LeRobotDataset; ``camera``
    is the front camera's dtype: ``video`` (MP4 files) or ``image`` (PNG bytes in the data
    files, ``use_videos=False``)."""
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        "observation.images.front": {
            "dtype": camera,
            "shape": (48, 64, 3),
            "names": ["height", "width", "channels"],
        },
        "observation.state": {"dtype": "float32", "shape": (3,), "names": ["x", "y", "z"]},
        "action": {"dtype": "float32", "shape": (4,), "names": ["dx", "dy", "dz", "grip"]},
    }
    dataset = LeRobotDataset.create(
        "local/pushing", fps=FPS, features=features, root=root, use_videos=camera == "video"
    )
    for episode, (length, task) in enumerate(zip(LENGTHS, TASKS, strict=True)):
        for frame in range(length):
            dataset.add_frame(
                {
                    "observation.images.front": frame_image(episode, frame),
                    "observation.state": frame_state(episode, frame),
                    "action": frame_action(episode, frame),
                    "task": task,
                }
            )
        dataset.save_episode()
    dataset.finalize()
    return root


CONFIG = {
    "format": "lerobot",
    "source": "pushing",
    "robot": "test arm",
    "clock": {"fps": FPS},
    "horizon": 1,
    "cameras": [{"name": "front", "topic": "observation.images.front"}],
    "state": {"topic": "observation.state", "names": ["x", "y", "z"]},
    "command": {
        "topic": "action",
        "names": ["dx", "dy", "dz", "grip"],
        "space": "eef_pose_delta",
        "frame": "base",
        "dim_kinds": ["position", "position", "position", "gripper"],
        "gripper_convention": {"open": 0.0, "closed": 1.0},
    },
    "task": {"topic": "task"},
    "outcome": {"sidecar": None},
}
LEROBOT_CONFIG = yaml.safe_dump(CONFIG)  # the same, as a YAML file holds it


V2_DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
V2_VIDEO_PATH = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"


def _stats(values: np.ndarray) -> dict:
    return {
        "min": values.min(axis=0).tolist(),
        "max": values.max(axis=0).tolist(),
        "mean": values.mean(axis=0).tolist(),
        "std": values.std(axis=0).tolist(),
        "count": [len(values)],
    }


def _encode_video(path: Path, images: list[np.ndarray]) -> None:
    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libsvtav1", rate=FPS)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
        for image in images:
            container.mux(stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")))
        container.mux(stream.encode(None))


def write_v2_dataset(root: Path, version: str = "v2.1", chunks_size: int = 2) -> Path:
    """The same three episodes in the v2.x layout as lerobot's documentation and its
    v2.1 -> v3.0 converter describe it: one data Parquet and one MP4 per episode in
    ``chunk-{episode_index // chunks_size}``, ``meta/episodes.jsonl``, ``meta/tasks.jsonl``,
    and ``meta/episodes_stats.jsonl`` (v2.1) or ``meta/stats.json`` (v2.0)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    meta = root / "meta"
    meta.mkdir(parents=True)
    tasks = sorted(set(TASKS), key=TASKS.index)
    scalar = {"shape": [1], "names": None}
    features = {
        "observation.images.front": {
            "dtype": "video",
            "shape": [48, 64, 3],
            "names": ["height", "width", "channels"],
            "info": {
                "video.fps": float(FPS),
                "video.height": 48,
                "video.width": 64,
                "video.channels": 3,
                "video.codec": "av1",
                "video.pix_fmt": "yuv420p",
                "video.is_depth_map": False,
                "has_audio": False,
            },
        },
        "observation.state": {"dtype": "float32", "shape": [3], "names": ["x", "y", "z"]},
        "action": {"dtype": "float32", "shape": [4], "names": ["dx", "dy", "dz", "grip"]},
        "timestamp": {"dtype": "float32", **scalar},
        "frame_index": {"dtype": "int64", **scalar},
        "episode_index": {"dtype": "int64", **scalar},
        "index": {"dtype": "int64", **scalar},
        "task_index": {"dtype": "int64", **scalar},
    }
    episodes, episode_stats, every, start = [], [], [], 0
    for episode, (length, task) in enumerate(zip(LENGTHS, TASKS, strict=True)):
        chunk = episode // chunks_size
        columns = {
            "observation.state": np.stack([frame_state(episode, i) for i in range(length)]),
            "action": np.stack([frame_action(episode, i) for i in range(length)]),
            "timestamp": (np.arange(length) / FPS).astype(np.float32),
            "frame_index": np.arange(length, dtype=np.int64),
            "episode_index": np.full(length, episode, dtype=np.int64),
            "index": np.arange(start, start + length, dtype=np.int64),
            "task_index": np.full(length, tasks.index(task), dtype=np.int64),
        }
        table = pa.table(
            {
                key: pa.array(list(value), pa.list_(pa.float32())) if value.ndim == 2 else value
                for key, value in columns.items()
            }
        )
        data_file = root / V2_DATA_PATH.format(episode_chunk=chunk, episode_index=episode)
        data_file.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, data_file)
        images = [frame_image(episode, i) for i in range(length)]
        _encode_video(
            root
            / V2_VIDEO_PATH.format(
                episode_chunk=chunk, video_key="observation.images.front", episode_index=episode
            ),
            images,
        )
        pixels = np.stack(images).astype(np.float64) / 255  # (T, H, W, C)
        stats = {k: _stats(v.reshape(length, -1).astype(np.float64)) for k, v in columns.items()}
        stats["observation.images.front"] = {
            k: np.asarray(v).reshape(-1, 1, 1).tolist() if k != "count" else v
            for k, v in _stats(pixels.reshape(-1, 3)).items()
        }
        stats["observation.images.front"]["count"] = [length]
        every.append(columns)
        episodes.append({"episode_index": episode, "tasks": [task], "length": length})
        episode_stats.append({"episode_index": episode, "stats": stats})
        start += length
    info = {
        "codebase_version": version,
        "robot_type": "test arm",
        "total_episodes": len(LENGTHS),
        "total_frames": start,
        "total_tasks": len(tasks),
        "total_videos": len(LENGTHS),
        "total_chunks": (len(LENGTHS) + chunks_size - 1) // chunks_size,
        "chunks_size": chunks_size,
        "fps": FPS,
        "splits": {"train": f"0:{len(LENGTHS)}"},
        "data_path": V2_DATA_PATH,
        "video_path": V2_VIDEO_PATH,
        "features": features,
    }
    (meta / "info.json").write_text(json.dumps(info, indent=4))
    lines = lambda rows: "".join(json.dumps(r) + "\n" for r in rows)  # noqa: E731
    (meta / "episodes.jsonl").write_text(lines(episodes))
    (meta / "tasks.jsonl").write_text(
        lines({"task_index": i, "task": t} for i, t in enumerate(tasks))
    )
    if version == "v2.1":
        (meta / "episodes_stats.jsonl").write_text(lines(episode_stats))
    else:
        whole = {  # v2.0 keeps only the dataset's statistics (numeric features here)
            key: _stats(np.concatenate([c[key].reshape(len(c[key]), -1) for c in every]))
            for key in every[0]
        }
        (meta / "stats.json").write_text(json.dumps(whole, indent=4))
    return root
