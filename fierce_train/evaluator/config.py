"""What a training stage is told: :class:`TrainConfig`, recorded in every snapshot's card.
Plain data, importable without torch (the command line takes its defaults from here)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 6
    executions_per_batch: int = 8
    pairs_per_batch: int = 8
    learning_rate: float = 1e-3
    weight_decay: float = 1e-4
    ema_decay: float = 0.95
    weights: dict[str, float] = field(
        default_factory=lambda: {
            "progress": 1.0,
            "preference": 0.5,
            "dynamics": 1.0,
            "failure": 1.0,
            "ranking": 0.5,
        }
    )
    progress_kind: str = "two_hot"
    lora_rank: int = 4  # adapt
    seed: int = 0
    split: str = "train"
    shuffle_buffer: int = 256  # executions held to shuffle the shard stream
    device: str = "auto"  # auto: cuda when available, else cpu; or any torch device name

    def to_dict(self) -> dict:
        return asdict(self)
