"""Versioned evaluator snapshots: ``weights.safetensors`` + ``card.json``.

The card records what a later scorer needs to use the snapshot unchanged and what produced
it: stage, parent snapshot, the sample manifests it was trained on (their sha256), round and
policy, the model and training configs, the calibrator, the text-embedding model, metrics.
A snapshot's id hashes its weights file, calibrator, stage and parent: identical training gives
identical ids, and a recalibrated snapshot (same weights) gets a new one.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from fierce_data.dataset.shards import atomic_path, atomic_write_bytes
from fierce_data.errors import FierceError
from fierce_data.hashing import sha256_file

from .calibration import Calibrator
from .model import Evaluator, EvaluatorConfig

WEIGHTS, CARD = "weights.safetensors", "card.json"


@dataclass
class Snapshot:
    path: Path
    model: Evaluator
    calibrator: Calibrator
    card: dict

    @property
    def id(self) -> str:
        return self.card["snapshot_id"]


def save_snapshot(path: Path, model: Evaluator, calibrator: Calibrator, card: dict) -> Snapshot:
    path.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    with atomic_path(path / WEIGHTS) as tmp:  # .weights.safetensors.PID.tmp until it is whole
        save_file(state, str(tmp), metadata={"format": "pt"})
    card = {
        **card,
        "weights_sha256": sha256_file(path / WEIGHTS),
        "model_config": model.config.to_dict(),
        "calibrator": calibrator.to_dict(),
    }
    card["snapshot_id"] = snapshot_id(card)
    text = json.dumps(card, indent=2, sort_keys=True) + "\n"
    atomic_write_bytes(path / CARD, text.encode())
    return Snapshot(path, model, calibrator, card)


class SnapshotError(FierceError, ValueError):
    """A snapshot that cannot be used: its card unreadable, or its files changed since it was
    written."""


class NotASnapshotError(SnapshotError, FileNotFoundError):
    """A path that holds no evaluator snapshot."""


def load_snapshot(path: Path) -> Snapshot:
    if not (path / CARD).exists() or not (path / WEIGHTS).exists():
        raise NotASnapshotError(f"{path}: not a snapshot (needs {WEIGHTS} and {CARD})")
    try:
        card = json.loads((path / CARD).read_text())
        unchanged = (
            sha256_file(path / WEIGHTS) == card["weights_sha256"]
            and snapshot_id(card) == card["snapshot_id"]
        )
    except (UnicodeDecodeError, ValueError, KeyError, TypeError) as err:
        why = f"{type(err).__name__} {err}"
        raise SnapshotError(f"{path / CARD}: not a snapshot card: {why}") from None
    if not unchanged:
        raise SnapshotError(f"{path}: {WEIGHTS} or {CARD} changed since the snapshot was written")
    model = Evaluator(EvaluatorConfig.from_dict(card["model_config"]))
    state = load_file(str(path / WEIGHTS))
    model.load_state_dict({k: v for k, v in state.items()}, strict=True)
    model.eval()
    return Snapshot(path, model, Calibrator.from_dict(card["calibrator"]), card)


def snapshot_id(card: dict) -> str:
    keys = ("weights_sha256", "calibrator", "stage", "parent_snapshot")
    text = json.dumps({k: card.get(k) for k in keys}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def weights_equal(a: Evaluator, b: Evaluator) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
