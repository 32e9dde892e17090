"""A small LeRobot v3.0 dataset written by lerobot's own writer (three pushing episodes, one
camera), and the source config that reads it; for the LeRobot reader's tests and the
mutation harness."""

from __future__ import annotations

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


def write_lerobot_dataset(root: Path) -> Path:
    """Write the dataset at ``root`` (which must not exist) with LeRobotDataset."""
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        "observation.images.front": {
            "dtype": "video",
            "shape": (48, 64, 3),
            "names": ["height", "width", "channels"],
        },
        "observation.state": {"dtype": "float32", "shape": (3,), "names": ["x", "y", "z"]},
        "action": {"dtype": "float32", "shape": (4,), "names": ["dx", "dy", "dz", "grip"]},
    }
    dataset = LeRobotDataset.create(
        "local/pushing", fps=FPS, features=features, root=root, use_videos=True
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
