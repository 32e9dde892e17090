"""The compact specialist: BC initialization from successful demonstrations, then RL on
relabelled replay with the BC encoder frozen (paper, "Evaluator-Guided Specialist
Refinement").

**What comes from lerobot** (the ``[lerobot]`` extra, 0.6): the actor is lerobot's
``GaussianActorPolicy`` (its small image encoder, nothing downloaded, plus the proprio state,
an MLP head with LayerNorm, a tanh-squashed Gaussian over the flattened chunk of H commands),
and BC's image augmentation is lerobot's ``random_shift`` (DrQ).

**BC** fits the actor's mean chunk to the demonstrations' chunks and its spread to what the
mean leaves (:func:`bc_loss`), through the encoder.

**Frozen features after BC.** The encoder BC fitted (image and state) is then frozen: every
observation of the replay is encoded once per round (:meth:`Specialist.transitions`), and RL
updates the actor's head and the critics on those vectors (:mod:`.learner`, which says why its
update is written here rather than lerobot's ``SACAlgorithm``). Why this encoder: it is the one
trained on this task's frames at the actor's resolution; a pretrained backbone shipped by a
package would need a download the specialist does not make (it runs offline), and the
evaluator's encoder sees 32 px frames for progress, not the actor's input. What was measured
before it (``benchmarks/rl_drift.py``): critic updates that trained an encoder the actor reads
moved the BC actor's mean-chunk error on the demonstrations from 0.11 to 0.17-0.24 with the
actor never updated; a frozen encoder cannot move.

**Acting.** :meth:`Specialist.act` is image decode, preprocessing, encoder and head: the mean
chunk, plus fixed Gaussian noise on every command when rollouts are collected. The evaluator
never runs in the control loop. Commands: the actor acts in the robot's native command space,
[-1, 1] per dimension (the sim's ``[dx, dy, dz, grip]``); reward tables hold canonical chunks,
turned into native units by a :class:`~.replay.CommandScale` (canonical = scale * native +
offset).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch import nn

from fierce_data.dataset.shards import atomic_path, atomic_write_bytes
from fierce_data.errors import FierceError
from fierce_data.hashing import sha256_file

from ..evaluator.devices import resolve_device
from .config import SpecialistConfig
from .learner import Learner, Transitions
from .replay import IMAGE, STATE, Replay, preprocess

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # the specialist downloads nothing


WEIGHTS, CARD = "specialist.safetensors", "specialist.json"
LEGACY = "specialist.pt"  # an earlier version's pickle: never loaded
COUNTER = "critic_updates"  # the learner's count, which the critic warm-up reads
CHECKPOINT_FORMAT, CHECKPOINT_VERSION = "fierce-specialist", 2


class NotASpecialistError(FierceError):
    """A path that holds no specialist checkpoint of this version, or one whose files do not
    make one (a tensor missing, of another shape, a config that is not this version's)."""


def _not_a_checkpoint(path: Path, why: str) -> NotASpecialistError:
    return NotASpecialistError(
        f"{path}: not a specialist checkpoint of this version (version {CHECKPOINT_VERSION}: "
        f"{WEIGHTS} and {CARD}); {why}"
    )


def _read_card(path: Path) -> dict:
    """The stored config of the checkpoint in ``path``, from ``specialist.json``, checked
    against this version and the weights file beside it."""
    card_path, weights = path / CARD, path / WEIGHTS
    if not card_path.is_file() or not weights.is_file():
        if (path / LEGACY).exists():
            why = (
                f"it holds {LEGACY}, an earlier version's pickle, which is not loaded (unpickling "
                "runs code); fit the specialist again"
            )
        else:
            missing = [p.name for p in (weights, card_path) if not p.is_file()]
            why = f"{' and '.join(missing)} missing"
        raise _not_a_checkpoint(path, why)
    try:
        card = json.loads(card_path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise _not_a_checkpoint(card_path, f"not JSON: {err}") from None
    if not isinstance(card, dict) or (card.get("format"), card.get("version")) != (
        CHECKPOINT_FORMAT,
        CHECKPOINT_VERSION,
    ):
        found = (card.get("format"), card.get("version")) if isinstance(card, dict) else card
        raise _not_a_checkpoint(card_path, f"format and version {found!r}")
    config = card.get("config")
    fields = set(SpecialistConfig.__dataclass_fields__)
    if not isinstance(config, dict) or not set(config) <= fields:
        found = sorted(set(config) - fields) if isinstance(config, dict) else config
        raise _not_a_checkpoint(card_path, f"field 'config' holds {found!r}, not config fields")
    if sha256_file(weights) != card.get("weights_sha256"):
        raise _not_a_checkpoint(
            weights, f"its sha256 is not the one {CARD} records (replaced, or a save interrupted)"
        )
    return config


def _read_tensors(weights: Path, expected: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The tensors of ``weights`` (safetensors only), every key of ``expected`` with its
    shape and dtype, no other."""
    try:
        tensors = load_file(str(weights))
    except Exception as err:  # safetensors' header and I/O errors have no common base
        raise _not_a_checkpoint(weights, f"not a safetensors file: {err}") from None
    missing = sorted(set(expected) - set(tensors))
    unexpected = sorted(set(tensors) - set(expected))
    if missing or unexpected:
        raise _not_a_checkpoint(
            weights,
            f"tensors missing: {missing[:5]} ({len(missing)}), "
            f"unexpected: {unexpected[:5]} ({len(unexpected)})",
        )
    for key, value in expected.items():
        found = tensors[key]
        if found.shape != value.shape or found.dtype != value.dtype:
            raise _not_a_checkpoint(
                weights,
                f"tensor {key!r} is {found.dtype} {tuple(found.shape)}, the config's "
                f"{value.dtype} {tuple(value.shape)}",
            )
    return tensors


def _require_lerobot():
    try:
        from lerobot.configs import FeatureType, PolicyFeature
        from lerobot.policies.gaussian_actor.configuration_gaussian_actor import (
            ActorNetworkConfig,
            GaussianActorConfig,
        )
        from lerobot.policies.gaussian_actor.modeling_gaussian_actor import GaussianActorPolicy
        from lerobot.rl.buffer import random_shift
    except ImportError as err:
        raise FierceError(f"the specialist needs the [lerobot] extra: {err}") from None
    return (
        FeatureType,
        PolicyFeature,
        ActorNetworkConfig,
        GaussianActorConfig,
        GaussianActorPolicy,
        random_shift,
    )


SQUASHED = 0.97  # |a| clip before atanh: demonstrations' saturated commands keep a finite NLL


def chunk_nll(mean: torch.Tensor, std: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """Per row, the negative log-likelihood of ``actions`` under the tanh Gaussian (mean, std),
    up to the tanh Jacobian, which does not depend on the parameters: a Gaussian's in the
    pre-tanh space, averaged over the chunk's dimensions."""
    u = torch.atanh(actions.clamp(-SQUASHED, SQUASHED))
    return (0.5 * ((u - mean) / std) ** 2 + torch.log(std)).mean(-1)


def bc_loss(mean: torch.Tensor, std: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """Per row: the mean chunk (through tanh) regresses the demonstrated chunk (MSE), and the
    spread fits what the mean leaves (:func:`chunk_nll` with the mean held). The likelihood
    alone pulls the mean towards the saturated commands' atanh; measured on the simulator's
    demonstrations, BC by the likelihood alone succeeded 0 of 10 times where the MSE mean
    succeeded 1-2 of 10 (both at the noise level of 10 tasks; an absolute-error mean did no
    better on 20)."""
    regression = ((torch.tanh(mean) - actions) ** 2).mean(-1)
    return regression + chunk_nll(mean.detach(), std, actions)


def _distribution(actor, observation):
    """The actor's pre-tanh mean and std (as lerobot's ``Policy.forward`` computes them)."""
    features = actor.encoder(observation)
    outputs = actor.network(features)
    std = torch.exp(actor.std_layer(outputs)).clamp(actor.std_min, actor.std_max)
    return actor.mean_layer(outputs), std


class MeanHead(nn.Module):
    """The actor's pre-tanh mean chunk from encoder features: the part of the actor RL
    updates (the encoder is frozen after BC; the spread head is BC's only)."""

    def __init__(self, actor):
        super().__init__()
        self.network, self.mean_layer = actor.network, actor.mean_layer

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.mean_layer(self.network(features))


FEATURE_BATCH = 512  # frames encoded at a time


def specialist_device(name: str) -> torch.device:
    """The device a name means (``auto``: CUDA when available, else the CPU); a name torch
    does not know, or a CUDA device this machine does not have, is refused here in one line,
    not at the first tensor."""
    try:
        device = resolve_device(name)
    except RuntimeError:  # torch's message lists every device type it was built for
        raise FierceError(f"device {name!r}: not a device name (cpu, cuda, cuda:N, auto)") from None
    if device.type == "cuda" and (device.index or 0) >= torch.cuda.device_count():
        found = torch.cuda.device_count()
        raise FierceError(f"device {name!r}: this machine has {found} CUDA device(s)")
    return device


class Specialist:
    """The actor and its learner (:class:`~.learner.Learner`), on ``device`` (a name, see
    :func:`specialist_device`): the actor, the critics and every feature tensor live there;
    frames, chunks and checkpoints are on the CPU."""

    def __init__(self, config: SpecialistConfig = SpecialistConfig(), device: str = "cpu"):
        feature_type, feature, actor_network, actor_config, policy_class, self._shift = (
            _require_lerobot()
        )
        torch.manual_seed(config.seed)
        self.config, self.device = config, specialist_device(device)
        size = config.image_size
        policy_config = actor_config(
            input_features={
                IMAGE: feature(type=feature_type.VISUAL, shape=(3, size, size)),
                STATE: feature(type=feature_type.STATE, shape=(config.state_dim,)),
            },
            output_features={
                "action": feature(type=feature_type.ACTION, shape=(config.chunk_dim,))
            },
            device="cpu",
            vision_encoder_name=None,  # lerobot's small CNN, trained from scratch by BC
            freeze_vision_encoder=False,
            shared_encoder=True,  # no critic encoder: the critics read the frozen features
            actor_network_kwargs=actor_network(hidden_dims=list(config.hidden)),
        )
        self.policy = policy_class(policy_config).to(self.device)
        self.actor = self.policy.actor
        self.learner = Learner(
            MeanHead(self.actor), self.actor.encoder.output_dim, config, self.device
        )

    # acting ---------------------------------------------------------------------------------
    @torch.no_grad()
    def act(self, frame: np.ndarray, state: np.ndarray, noise: float = 0.0) -> np.ndarray:
        """The deployed specialist: a uint8 RGB frame (any size) and the proprio state -> the
        mean chunk (H, D) in native command units; ``noise`` > 0 adds Gaussian noise of that
        std to every command (clipped to [-1, 1]), as rollouts that collect replay do."""
        size = self.config.image_size
        if frame.shape[:2] != (size, size):
            frame = cv2.resize(frame, (size, size), interpolation=cv2.INTER_AREA)
        features = self.features(frame[None], np.asarray(state, np.float32)[None])
        chunk = self.learner.acting_chunk(features)[0]
        if noise:
            chunk = (chunk + noise * torch.randn_like(chunk)).clamp(-1.0, 1.0)
        return chunk.view(self.config.horizon, self.config.action_dim).cpu().numpy()

    @torch.no_grad()
    def features(self, frames: np.ndarray, states: np.ndarray) -> torch.Tensor:
        """The encoder's output for uint8 RGB frames (N, S, S, 3) and states (N, state_dim),
        in eval mode (no dropout): what the head and the critics read."""
        self.policy.eval()
        parts = [
            self.actor.encoder(
                {
                    IMAGE: preprocess(frames[i : i + FEATURE_BATCH]).to(self.device),
                    STATE: torch.from_numpy(states[i : i + FEATURE_BATCH]).to(self.device),
                }
            )
            for i in range(0, len(frames), FEATURE_BATCH)
        ]
        width = self.actor.encoder.output_dim
        return torch.cat(parts) if parts else torch.zeros(0, width, device=self.device)

    def transitions(self, replay: Replay) -> Transitions:
        """A replay's transitions as the learner reads them: each frame encoded once."""
        on_device = [
            torch.from_numpy(a).to(self.device)
            for a in (replay.actions, replay.rewards, replay.done, replay.discount)
        ]
        return Transitions(
            self.features(replay.frames, replay.states),
            *on_device,
            self.features(replay.next_frames, replay.next_states),
            torch.from_numpy(replay.returns).to(self.device),
        )

    # learning -------------------------------------------------------------------------------
    def behaviour_clone(
        self, demos: Replay, steps: int | None = None, seed: int | None = None
    ) -> list[float]:
        """BC (:func:`bc_loss`) from the actor as it is, the encoder trained with the head,
        ``steps`` (the config's ``bc_steps``) batches drawn by ``seed`` (the config's); returns
        the loss of every step."""
        c = self.config
        optimizer = torch.optim.Adam(self.actor.parameters(), lr=c.learning_rate)
        seed = c.seed if seed is None else seed
        generator = np.random.default_rng([seed, 1])
        torch.manual_seed(seed)  # lerobot's random shift draws from torch's generator
        self.policy.train()
        losses = []
        for _ in range(c.bc_steps if steps is None else steps):
            rows = generator.integers(0, len(demos), min(c.bc_batch, len(demos)))
            batch = demos.batch(rows, self.augment, self.device)
            mean, std = _distribution(self.actor, batch["state"])
            loss = bc_loss(mean, std, batch["action"]).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            losses.append(float(loss.detach()))
        self.learner.keep_reference()  # the BC actor, IBRL's reference
        return losses

    def augment(self, images: torch.Tensor) -> torch.Tensor:
        """lerobot's random shift (DrQ) of a batch of images by up to ``augment_pad`` pixels."""
        pad = self.config.augment_pad
        return self._shift(images, pad=pad) if pad else images

    def update(self, batches: Iterator[tuple[Transitions, torch.Tensor]]) -> dict:
        """One learner step (:meth:`~.learner.Learner.update`) on feature batches."""
        return self.learner.update(batches)

    def save(self, path: Path) -> None:
        """The checkpoint in ``path``: every tensor in ``specialist.safetensors`` (keys
        ``policy.*``, ``critics.*``, ``target.*``, ``reference.*`` and ``critic_updates``;
        the optimizers' moments are not kept) and the config in ``specialist.json``
        (:data:`CHECKPOINT_VERSION`, the weights' sha256), each written aside and renamed, the
        weights first. A ``specialist.pt`` of an earlier version in
        ``path`` is removed: it is the checkpoint this one replaces."""
        path.mkdir(parents=True, exist_ok=True)
        with atomic_path(path / WEIGHTS) as tmp:
            save_file(self._tensors(), str(tmp))
        card = {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "config": self.config.to_dict(),
            "weights_sha256": sha256_file(path / WEIGHTS),
        }
        text = json.dumps(card, indent=2, sort_keys=True) + "\n"
        atomic_write_bytes(path / CARD, text.encode())
        (path / LEGACY).unlink(missing_ok=True)

    def _state(self) -> dict[str, torch.Tensor]:
        """Every tensor of the checkpoint under its prefixed key (the modules' own tensors)."""
        parts = {
            "policy": self.policy.state_dict(),
            "critics": self.learner.critics.state_dict(),
            "target": self.learner.target.state_dict(),
            "reference": self.learner.reference.state_dict(),
        }
        state = {f"{part}.{k}": v for part, entries in parts.items() for k, v in entries.items()}
        return {**state, COUNTER: torch.tensor(self.learner.critic_updates)}

    def _tensors(self) -> dict[str, torch.Tensor]:
        """:meth:`_state`, each tensor a copy of its own: lerobot's modules share parameters
        (the actor's encoder appears under two names in the policy, and in the critics' with a
        shared encoder), which safetensors refuses; a load writes the same values into the
        tied parameter once per name."""
        return {k: v.detach().clone().contiguous().cpu() for k, v in self._state().items()}

    @classmethod
    def load(cls, path: Path, device: str = "cpu", **overrides) -> Specialist:
        """A saved specialist (:meth:`save`) on ``device``; ``overrides`` replace config fields
        that leave
        the weights' shapes alone (a learner variant of the same weights, e.g. ``bc_weight``).
        Reads ``specialist.json`` and ``specialist.safetensors`` only, never a pickle: a
        directory without them (one holding an earlier version's ``specialist.pt``), or whose
        tensors are not this config's, raises :class:`NotASpecialistError`."""
        path = Path(path)
        stored = _read_card(path)
        config = {**stored, **overrides}
        config["hidden"] = tuple(config["hidden"])
        specialist = cls(SpecialistConfig(**config), device)
        tensors = _read_tensors(path / WEIGHTS, specialist._state())
        parts = {
            "policy": specialist.policy,
            "critics": specialist.learner.critics,
            "target": specialist.learner.target,
            "reference": specialist.learner.reference,
        }
        for part, module in parts.items():
            prefix = f"{part}."
            state = {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}
            module.load_state_dict(state, strict=True)
        specialist.learner.critic_updates = int(tensors[COUNTER])
        return specialist
