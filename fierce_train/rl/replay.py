"""The specialist's replay: bootstrap-valid transitions of the reward tables
(:mod:`.relabel`) as uint8 frames, states and native chunks with r_t, d_t and gamma^l
(:class:`Replay`), rebuilt every round because every round relabels the whole replay with a
new snapshot (frames stay uint8: lerobot's ``ReplayBuffer`` stores them as float32, 4x the
memory); and the map between the reward tables' canonical chunks and the robot's native
commands (:class:`CommandScale`). The learner reads a replay as frozen features
(:meth:`.specialist.Specialist.transitions`)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np
import polars as pl
import torch

from fierce_data.errors import FierceError


class ReplayError(FierceError, ValueError):
    """Demonstrations or rollouts the specialist cannot act on: commands in more than one
    convention, or a command layout that is not a per-dimension affine map."""


@dataclass(frozen=True)
class CommandScale:
    """canonical = scale * native + offset, per command dimension."""

    scale: tuple[float, ...]
    offset: tuple[float, ...]

    def to_native(self, canonical: np.ndarray) -> np.ndarray:
        return (canonical - np.asarray(self.offset)) / np.asarray(self.scale)

    @classmethod
    def from_layout(cls, layout) -> CommandScale:
        """The map a restored dataset's command layout
        (:class:`fierce_data.restore.canonical.CommandLayout`: units, gripper convention)
        applies to native commands, read off it at -1, 0, 0.5 and 1; a layout that is not
        affine and unmixed per dimension (a rotation converted to a rotation vector) raises."""
        width = len(layout.raw_names)
        probe = np.array([0.0, 1.0, -1.0, 0.5])[:, None].repeat(width, 1)
        out = layout.to_canonical(probe)
        offset, scale = out[0], out[1] - out[0]
        affine = out.shape[1] == width and np.allclose(out[2:], offset + probe[2:] * scale)
        if not affine or not scale.all():
            raise ReplayError(
                f"the command layout {list(layout.kinds)} is not a per-dimension affine map; "
                "the specialist acts in native units through one"
            )
        return cls(tuple(scale.tolist()), tuple(offset.tolist()))


def command_scale_of(directory: Path) -> CommandScale:
    """The :class:`CommandScale` of a restored dataset, or of the dataset a sample directory
    was labelled from: the command convention its episodes recorded, which must be one."""
    from fierce_data.label.manifest import read_sample_manifest
    from fierce_data.restore.canonical import CommandLayout

    dataset = Path(directory)
    if (dataset / "manifest.json").exists() and not any(dataset.glob("*/episodes.parquet")):
        manifest = read_sample_manifest(dataset)
        dataset = Path(manifest["dataset"])
        if not dataset.is_dir():
            raise FileNotFoundError(
                f"{directory / 'manifest.json'}: field 'dataset' names {dataset}, which is "
                "gone; the command units are read from the episodes of that dataset"
            )
    files = sorted(dataset.glob("*/episodes.parquet"))
    if not files:
        raise FileNotFoundError(f"{dataset}: no episodes.parquet; not a restored dataset")
    conventions = (
        pl.read_parquet(files, columns=["command_convention"])["command_convention"]
        .drop_nulls()
        .unique()
        .to_list()
    )
    if len(conventions) != 1:
        raise ReplayError(
            f"{dataset}: field 'command_convention' of its episodes holds {len(conventions)} "
            "conventions; the specialist needs exactly one"
        )
    return CommandScale.from_layout(CommandLayout.from_convention(json.loads(conventions[0])))


IMAGE, STATE = "observation.image", "observation.state"


class ReplayShape(Protocol):
    """What a replay reads of a :class:`~.specialist.SpecialistConfig`: the sizes of its
    observations and chunks."""

    @property
    def image_size(self) -> int: ...

    @property
    def state_dim(self) -> int: ...

    @property
    def horizon(self) -> int: ...

    @property
    def action_dim(self) -> int: ...

    @property
    def chunk_dim(self) -> int: ...


def preprocess(frames: np.ndarray) -> torch.Tensor:
    """uint8 frames (B, S, S, 3) RGB -> float (B, 3, S, S) in [-1, 1]."""
    return torch.from_numpy(frames).permute(0, 3, 1, 2).float().div_(127.5).sub_(1.0)


def decode_frame(jpeg: bytes, size: int) -> np.ndarray:
    """A JPEG frame as uint8 RGB (size, size, 3)."""
    image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError("undecodable frame")
    if image.shape[:2] != (size, size):
        image = cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


@dataclass
class Replay:
    """Bootstrap-valid transitions as tensors: uint8 frames (N, S, S, 3) at t and t + l, states,
    native chunks (N, H * D), rewards, d_t, gamma^l and the Monte-Carlo return G_t of the
    decision's own trajectory (:func:`returns_to_go`)."""

    frames: np.ndarray
    next_frames: np.ndarray
    states: np.ndarray
    next_states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    done: np.ndarray
    discount: np.ndarray
    returns: np.ndarray
    transition_ids: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.rewards)

    @classmethod
    def from_rewards(
        cls,
        directories: Sequence[Path],
        scale: CommandScale,
        config: ReplayShape,
        where: pl.Expr | None = None,
    ) -> Replay:
        """The bootstrap-valid transitions of reward tables (``where`` filters their rows, e.g.
        the demonstrations' trajectories)."""
        return cls.from_table(read_rewards(directories), scale, config, where)

    @classmethod
    def from_table(
        cls,
        table: pl.DataFrame,
        scale: CommandScale,
        config: ReplayShape,
        where: pl.Expr | None = None,
    ) -> Replay:
        """:meth:`from_rewards` of reward rows already read (:func:`read_rewards`)."""
        if table.height:  # G_t over every decision of a trajectory, then the valid ones
            table = table.with_columns(pl.Series("mc_return", returns_to_go(table)))
            table = table.filter(pl.col("bootstrap_valid"))
            if where is not None:
                table = table.filter(where)
        size, width = config.image_size, config.state_dim
        frames = np.zeros((table.height, size, size, 3), np.uint8)
        next_frames = np.zeros_like(frames)
        states = np.zeros((table.height, width), np.float32)
        next_states = np.zeros_like(states)
        actions = np.zeros((table.height, config.chunk_dim), np.float32)
        for i, row in enumerate(table.iter_rows(named=True)):
            frames[i] = decode_frame(row["frame"], size)
            states[i] = _padded(row["state"], width)
            if not row["done"]:  # a terminal's next observation is masked: zeros
                next_frames[i] = decode_frame(row["next_frame"], size)
                next_states[i] = _padded(row["next_state"], width)
            chunk = np.asarray(row["chunk"], np.float64)[: config.horizon, : config.action_dim]
            native = np.zeros((config.horizon, config.action_dim))
            native[: len(chunk)] = np.clip(scale.to_native(chunk), -1.0, 1.0)
            if len(chunk) < config.horizon:  # a short stored chunk holds its last command
                native[len(chunk) :] = native[len(chunk) - 1]
            actions[i] = native.ravel()

        def column(name):
            return table[name].to_numpy().astype(np.float32) if table.height else np.zeros(0)

        return cls(
            frames,
            next_frames,
            states,
            next_states,
            actions,
            column("reward"),
            column("done"),
            column("discount"),
            column("mc_return"),
            table["transition_id"].to_list() if table.height else [],
        )

    def batch(self, rows: np.ndarray, augment=None, device: torch.device | None = None) -> dict:
        """BC's batch of ``rows`` on ``device`` (the CPU by default): the observation at t
        (``augment`` applied to its images there) and the chunk."""
        images = preprocess(self.frames[rows]).to(device)
        return {
            "state": {
                IMAGE: augment(images) if augment else images,
                STATE: torch.from_numpy(self.states[rows]).to(device),
            },
            "action": torch.from_numpy(self.actions[rows]).to(device),
        }


def returns_to_go(table: pl.DataFrame) -> np.ndarray:
    """The Monte-Carlo return of every row of a reward table, in the table's row order:
    G_t = r_t + (1 - d_t) * gamma^l * G_{t+l} along each trajectory's decisions (by
    ``anchor_step``), 0 after its last. NaN where a decision at or after t has no reward (an
    excluded transition: an unknown outcome, a truncation): the return is unknown there, not 0."""
    if not table.height:
        return np.zeros(0)
    rows = table.select("trajectory_id", "anchor_step", "reward", "done", "discount")
    rows = rows.with_row_index("row").sort("trajectory_id", "anchor_step")
    reward = rows["reward"].to_numpy().astype(np.float64)
    done = rows["done"].to_numpy()
    discount = rows["discount"].to_numpy().astype(np.float64)
    trajectory = rows["trajectory_id"].to_numpy()
    returns = np.zeros(rows.height)
    for i in range(rows.height - 1, -1, -1):
        last = i == rows.height - 1 or trajectory[i + 1] != trajectory[i]
        returns[i] = reward[i] + (0.0 if last or done[i] else discount[i] * returns[i + 1])
    out = np.empty_like(returns)
    out[rows["row"].to_numpy()] = returns
    return out


def read_rewards(directories: Sequence[Path]) -> pl.DataFrame:
    """Every row of the reward tables of ``directories`` (:mod:`.relabel`)."""
    files = sorted(f for d in directories for f in Path(d).glob("*/rewards-*.parquet"))
    return pl.read_parquet(files) if files else pl.DataFrame()


def _padded(values, width: int) -> np.ndarray:
    out = np.zeros(width, np.float32)
    values = np.asarray(values or [], np.float32)[:width]
    out[: len(values)] = values
    return out
