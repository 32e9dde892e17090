"""The compact specialist: BC initialization from successful demonstrations, then RLPD-style
SAC on relabelled replay (paper, "Evaluator-Guided Specialist Refinement").

**What comes from lerobot** (the ``[lerobot]`` extra, 0.6): the actor is lerobot's
``GaussianActorPolicy`` (its small image encoder, nothing downloaded, plus the proprio state,
an MLP head with LayerNorm, a tanh-squashed Gaussian over the flattened chunk of H commands)
and the learner is lerobot's ``SACAlgorithm`` (a LayerNorm critic ensemble with a random pair
for the target, a high update-to-data ratio, entropy tuning). The actor and the critic have an
encoder each (lerobot's ``shared_encoder=False``): the critic's starts as a copy of the one BC
fitted. lerobot's image shift (``random_shift``) augments both observations of every batch,
as DrQ does.

**What is written here, and why.**

* *The per-transition discount.* lerobot's SAC has one scalar ``discount``; a transition of
  l commands is discounted by gamma^l. Its target is r + (1 - done) * discount * Q'; with
  ``discount = 1`` and the mask ``done = 1 - (1 - d_t) * gamma^l`` that is exactly
  r + (1 - d_t) * gamma^l * Q', so the stored gamma^l and d_t go in through the mask and no
  lerobot code is changed (:func:`~.replay.bellman_mask`).
* *The replay.* lerobot's ``ReplayBuffer`` stores images as float32 (4x the memory of the
  frames) and is filled transition by transition; here every round relabels the whole replay
  with a new snapshot, so :class:`~.replay.Replay` is rebuilt from the reward tables
  (:mod:`.relabel`) as uint8 frames, keeping only bootstrap-valid transitions (excluded ones
  never enter the Bellman update). :func:`~.replay.symmetric_batches` draws half of every
  batch from the demonstrations and half from online replay (RLPD's symmetric sampling; all
  from the demonstrations while there is no online data).
* *BC, and demonstrations that keep regularizing.* BC fits the actor's mean chunk to the
  demonstrations' chunks and its spread to what the mean leaves (:func:`bc_loss`), through
  the encoder: the chunks a round samples are then as varied as the demonstrations, not those
  of an untrained std. During RL the same loss on the demonstration half of every batch is
  added to lerobot's actor loss with weight ``bc_weight`` (``_RegularizedSAC``, a subclass of
  ``SACAlgorithm`` overriding its actor loss), so that a critic that has seen a few hundred
  transitions does not drag the actor away from what worked.
* *Why two encoders and a weight of 10* (``benchmarks/rl_drift.py``: the BC actor's mean-chunk
  error on the demonstrations after 60 learner steps, BC 0.11, a constant chunk 0.39): with
  lerobot's shared encoder and weight 1 it rose to 0.28 — the critic's updates of the encoder
  the actor reads moved it to 0.17-0.24 with the actor never updated —, with two encoders and
  weight 1 to 0.22, weight 3 0.15, weight 10 0.12.

Commands: the actor acts in the robot's native command space, [-1, 1] per dimension (the
sim's ``[dx, dy, dz, grip]``); reward tables hold canonical chunks, turned into native units by
a :class:`~.replay.CommandScale` (canonical = scale * native + offset). The evaluator never
runs in the control loop: :meth:`Specialist.act` is image decode, preprocessing, encoder and
head.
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

from fierce_data.dataset.shards import atomic_path, atomic_write_bytes
from fierce_data.errors import FierceError
from fierce_data.hashing import sha256_file

from .config import SpecialistConfig
from .replay import DEMO, IMAGE, STATE, Replay, preprocess

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # the specialist downloads nothing


WEIGHTS, CARD = "specialist.safetensors", "specialist.json"
LEGACY = "specialist.pt"  # an earlier version's pickle: never loaded
LOG_ALPHA = "log_alpha"
CHECKPOINT_FORMAT, CHECKPOINT_VERSION = "fierce-specialist", 1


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
            CriticNetworkConfig,
            GaussianActorConfig,
        )
        from lerobot.policies.gaussian_actor.modeling_gaussian_actor import GaussianActorPolicy
        from lerobot.rl.algorithms.sac.sac_algorithm import SACAlgorithm, SACAlgorithmConfig
        from lerobot.rl.buffer import random_shift
    except ImportError as err:
        raise FierceError(f"the specialist needs the [lerobot] extra: {err}") from None
    return (
        FeatureType,
        PolicyFeature,
        ActorNetworkConfig,
        CriticNetworkConfig,
        GaussianActorConfig,
        GaussianActorPolicy,
        SACAlgorithm,
        SACAlgorithmConfig,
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


def _sac_subclass(base):
    class _RegularizedSAC(base):
        """lerobot's SAC with the demonstrations' likelihood in the actor loss: the actor loss
        is computed on the last batch ``update`` pulled, whose demonstration rows
        :meth:`Specialist.update` recorded in ``demo_rows``."""

        bc_weight = 0.0
        demo_rows: torch.Tensor | None = None

        def _compute_loss_actor(self, batch):
            loss = super()._compute_loss_actor(batch)
            if not self.bc_weight or self.demo_rows is None or not self.demo_rows.any():
                return loss
            rows = self.demo_rows
            features = batch.get("observation_feature")
            observation = {k: v[rows] for k, v in batch["state"].items()}
            cached = None if features is None else features[rows]
            shared = self.policy.shared_encoder  # a shared encoder is the critic's to train
            mean, std = _distribution(self.policy.actor, observation, cached, detach=shared)
            return loss + self.bc_weight * bc_loss(mean, std, batch["action"][rows]).mean()

    return _RegularizedSAC


def _distribution(actor, observation, cached=None, detach=True):
    """The actor's pre-tanh mean and std (as lerobot's ``Policy.forward`` computes them)."""
    features = actor.encoder(observation, cache=cached, detach=detach)
    outputs = actor.network(features)
    std = torch.exp(actor.std_layer(outputs)).clamp(actor.std_min, actor.std_max)
    return actor.mean_layer(outputs), std


class Specialist:
    """The actor and its SAC learner."""

    def __init__(self, config: SpecialistConfig = SpecialistConfig()):
        (
            feature_type,
            feature,
            actor_network,
            critic_network,
            actor_config,
            policy_class,
            sac_class,
            sac_config,
            self._shift,
        ) = _require_lerobot()
        torch.manual_seed(config.seed)
        self.config = config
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
            vision_encoder_name=None,  # lerobot's small CNN, trained from scratch
            freeze_vision_encoder=False,
            shared_encoder=config.shared_encoder,
            actor_network_kwargs=actor_network(hidden_dims=list(config.hidden)),
        )
        self.policy = policy_class(policy_config)
        self.sac = _sac_subclass(sac_class)(
            policy=self.policy,
            config=sac_config(
                policy_config=policy_config,
                num_critics=config.critics,
                num_subsample_critics=config.target_critics,
                critic_network_kwargs=critic_network(hidden_dims=list(config.hidden)),
                temperature_init=config.temperature_init,
                utd_ratio=config.utd,
                discount=1.0,  # the per-transition gamma^l is in the mask (bellman_mask)
                actor_lr=config.learning_rate,
                critic_lr=config.learning_rate,
                temperature_lr=config.learning_rate,
            ),
        )
        self.sac.bc_weight = config.bc_weight
        self.sac.make_optimizers_and_scheduler()

    # acting ---------------------------------------------------------------------------------
    def _mean_chunk(self, observation: dict[str, torch.Tensor]) -> torch.Tensor:
        return torch.tanh(_distribution(self.policy.actor, observation)[0])

    @torch.no_grad()
    def act(self, frame: np.ndarray, state: np.ndarray, noise: float = 0.0) -> np.ndarray:
        """The deployed specialist: a uint8 RGB frame (any size) and the proprio state -> the
        mean chunk (H, D) in native command units. ``noise`` > 0 samples, as rollouts that
        collect replay do: 1 from the actor's fitted distribution (lerobot's sampler), another
        value tanh(mean + noise * std * N(0, 1)), its spread scaled."""
        self.policy.eval()
        size = self.config.image_size
        if frame.shape[:2] != (size, size):
            frame = cv2.resize(frame, (size, size), interpolation=cv2.INTER_AREA)
        device = next(self.policy.parameters()).device
        observation = {
            IMAGE: preprocess(frame[None]).to(device),
            STATE: torch.as_tensor(state, dtype=torch.float32, device=device)[None],
        }
        if noise == 1.0:
            chunk = self.policy.actor(observation)[0][0]
        elif noise:
            mean, std = _distribution(self.policy.actor, observation)
            chunk = torch.tanh(mean + noise * std * torch.randn_like(std))[0]
        else:
            chunk = self._mean_chunk(observation)[0]
        return chunk.view(self.config.horizon, self.config.action_dim).cpu().numpy()

    # learning -------------------------------------------------------------------------------
    def behaviour_clone(self, demos: Replay, steps: int | None = None) -> list[float]:
        """BC initialization (:func:`bc_loss`), the encoder trained with the head; returns the
        loss of every step."""
        c = self.config
        optimizer = torch.optim.Adam(self.policy.actor.parameters(), lr=c.learning_rate)
        generator = np.random.default_rng([c.seed, 1])
        self.policy.train()
        losses = []
        for _ in range(c.bc_steps if steps is None else steps):
            rows = generator.integers(0, len(demos), min(c.bc_batch, len(demos)))
            batch = demos.batch(rows, self.augment)
            mean, std = _distribution(self.policy.actor, batch["state"], detach=False)
            loss = bc_loss(mean, std, batch["action"]).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            losses.append(float(loss.detach()))
        if not c.shared_encoder:  # the critic's own encoder starts from the fitted features
            self.policy.encoder_critic.load_state_dict(self.policy.actor.encoder.state_dict())
        return losses

    def augment(self, images: torch.Tensor) -> torch.Tensor:
        """lerobot's random shift (DrQ) of a batch of images by up to ``augment_pad`` pixels."""
        pad = self.config.augment_pad
        return self._shift(images, pad=pad) if pad else images

    def update(self, batches: Iterator[dict]) -> dict:
        """One SAC step of lerobot's learner: ``utd`` critic updates, then actor and
        temperature; returns its losses."""
        self.policy.train()

        def marked():
            for batch in batches:
                self.sac.demo_rows = batch.pop(DEMO, None)
                yield batch

        stats = self.sac.update(marked())
        return {**stats.losses, "temperature": self.sac.temperature}

    def save(self, path: Path) -> None:
        """The checkpoint in ``path``: every tensor in ``specialist.safetensors`` (keys
        ``policy.*``, ``critics.*``, ``target.*`` and ``log_alpha``) and the config in
        ``specialist.json`` (:data:`CHECKPOINT_VERSION`, the weights' sha256), each written
        aside and renamed, the weights first. A ``specialist.pt`` of an earlier version in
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
            "critics": self.sac.critic_ensemble.state_dict(),
            "target": self.sac.critic_target.state_dict(),
        }
        state = {f"{part}.{k}": v for part, entries in parts.items() for k, v in entries.items()}
        return {**state, LOG_ALPHA: self.sac.log_alpha}

    def _tensors(self) -> dict[str, torch.Tensor]:
        """:meth:`_state`, each tensor a copy of its own: lerobot's modules share parameters
        (the actor's encoder appears under two names in the policy, and in the critics' with a
        shared encoder), which safetensors refuses; a load writes the same values into the
        tied parameter once per name."""
        return {k: v.detach().clone().contiguous().cpu() for k, v in self._state().items()}

    @classmethod
    def load(cls, path: Path, **overrides) -> Specialist:
        """A saved specialist (:meth:`save`); ``overrides`` replace config fields that leave
        the weights' shapes alone (a learner variant of the same weights, e.g. ``bc_weight``).
        Reads ``specialist.json`` and ``specialist.safetensors`` only, never a pickle: a
        directory without them (one holding an earlier version's ``specialist.pt``), or whose
        tensors are not this config's, raises :class:`NotASpecialistError`."""
        path = Path(path)
        stored = _read_card(path)
        config = {**stored, **overrides}
        config["hidden"] = tuple(config["hidden"])
        specialist = cls(SpecialistConfig(**config))
        tensors = _read_tensors(path / WEIGHTS, specialist._state())
        parts = {
            "policy": specialist.policy,
            "critics": specialist.sac.critic_ensemble,
            "target": specialist.sac.critic_target,
        }
        for part, module in parts.items():
            prefix = f"{part}."
            state = {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}
            module.load_state_dict(state, strict=True)
        with torch.no_grad():
            specialist.sac.log_alpha.copy_(tensors[LOG_ALPHA])
        return specialist
