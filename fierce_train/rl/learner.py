"""The specialist's RL update, on frozen features: a critic ensemble, its Bellman target and
a BC-regularized actor step, read top to bottom.

**What it learns from.** A transition is one decision: the features z_t of the observation at
t (the BC-fitted encoder's output, frozen after BC and computed once per frame, see
:mod:`.specialist`), the chunk A_t of H commands in native units, the reward r_t of the whole
chunk (:mod:`.relabel`, or the simulator's own for the oracle condition), d_t, gamma^l,
z_{t+l} and the Monte-Carlo return G_t its trajectory earned from t on. With the encoder
frozen every update is an MLP step on vectors, which is what makes several critic updates per
collected transition affordable on a CPU.

**The critic** (:class:`CriticEnsemble`): E LayerNorm MLPs Q_j(z, A) evaluated as one batched
matrix product. Its target, with the chunk's own discount (:func:`bellman_target`)::

    y_t = r_t + (1 - d_t) * gamma^l * min_{j in S} Qbar_j(z_{t+l}, A'),
    A'  = clip(mu(z_{t+l}) + clip(sigma' * N(0, 1), -c, c), -1, 1)

with Qbar the Polyak-averaged target ensemble, S a random subset of ``target_critics`` of its
members (RLPD; all of them for E = 2: TD3's clipped double Q) and A' the current actor's mean
chunk with clipped target-policy smoothing noise (TD3). Every member regresses y_t.

**A Monte-Carlo lower bound** (``mc_bound``; MCAC, Wilcox et al. 2022, for sparse rewards
from demonstrations): y_t is replaced by max(y_t, G_t), the return the decision's own
trajectory earned, where G_t is known (not after an excluded transition). The return of a
chunk that was executed is a value the critics need not wait for bootstrapping to carry
back, one decision per target update; fitted afresh on a run's replay, critics regressed onto G_t
ranked held-out returns better than Bellman ones (``benchmarks/critic_probe.py``).

**IBRL's reference actor** (``reference``): the BC actor's head is kept frozen beside the one
RL trains, and the critics choose between their chunks, for acting (the higher mean Q) and in
the target (the higher min over S), so the specialist acts as BC wherever the critics do not
value the RL chunk higher.

**A bounded residual** (``residual`` eps, 0.2 by default; Policy Decorator / ResFiT): the
actor's chunk is the frozen BC reference's plus eps * tanh(head(z) - reference(z)); the head
starts as BC's, so RL starts from BC exactly and can move no command further than eps from
it. Measured without it (``benchmarks/specialist_drift.py``; oracle reward, IBRL's
selection): the RL chunk sat 0.5-0.66 per command from BC's from the first round on, the
critics valued it above BC's at 99-100 % of the visited states and the evaluation fell below
BC's: the actor followed the critics' extrapolation, not a better chunk. With eps = 0.2 the
same reward lifted the evaluation above BC's (docs/results.md).

**The actor** is the deterministic mean chunk mu(z) = tanh(mean head), explored by fixed
Gaussian noise of ``collect_noise`` on every command when rollouts are collected (IBRL's fixed
exploration: the fitted spread of a 32-dimensional chunk destroyed the BC chunk, 2 successes of
60 against 9 with the mean). Its loss is TD3+BC's::

    L_actor = -mean_j Q_j(z, mu(z)) / mean|Q| + bc_weight * ||mu(z_demo) - A_demo||^2

the Q term normalized by its own magnitude (so ``bc_weight`` keeps its meaning whatever the
reward's scale) and the BC term on the batch's demonstration rows only. With ``actor="awac"``
(AWAC, Nair et al. 2020, built for RL from demonstrations) the actor never follows the
critics' gradient: it regresses onto the chunks the batch holds, demonstrations' and
collected alike, each weighted by how much better the critics value it than the actor's own::

    A_i = mean_j Q_j(z_i, A_i) - mean_j Q_j(z_i, mu(z_i)),
    L_actor = mean_i min(exp(A_i / (T * std A)), 20) * ||mu(z_i) - A_i||^2

so the actor can only move toward chunks that were executed (no extrapolation of the critics
to chunks nobody tried), and T, read in units of the batch's spread of advantages, keeps its
meaning whatever the reward's scale.

**The schedule** (:meth:`Learner.update`): ``utd`` critic updates per actor update; the first
``warmup_updates`` critic updates leave the actor untouched (WSRL / IBRL's critic warm-up: a
critic that has seen no online data must not steer a BC actor). Batches are drawn half from the
demonstrations and half from online replay (RLPD's symmetric sampling).

Why not lerobot's ``SACAlgorithm`` (its actor network is still lerobot's): its critics
re-encode images every update (a cached feature is only used with a shared, frozen encoder),
it has one scalar discount, and its entropy-tuned actor has no BC term; the update here is
short enough to read and is tested against a hand computation.
"""

from __future__ import annotations

import copy
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from .config import SpecialistConfig

TARGET_NOISE, TARGET_NOISE_CLIP = 0.1, 0.3  # TD3's target-policy smoothing (native units)
AWAC_MAX_WEIGHT = 20.0  # of a row's advantage weight (AWAC / IQL clip theirs alike)
ACTORS = ("td3bc", "awac")


@dataclass
class Transitions:
    """Decisions as feature tensors: z_t (N, F), chunk (N, H*D), r_t, d_t, gamma^l, z_{t+l}
    and G_t (NaN where unknown)."""

    features: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    done: torch.Tensor
    discount: torch.Tensor
    next_features: torch.Tensor
    returns: torch.Tensor

    def __len__(self) -> int:
        return len(self.rewards)

    def rows(self, index: np.ndarray) -> Transitions:
        i = torch.as_tensor(index, device=self.rewards.device)
        return Transitions(*(getattr(self, f)[i] for f in self.__dataclass_fields__))

    @staticmethod
    def cat(parts: list[Transitions]) -> Transitions:
        fields = Transitions.__dataclass_fields__
        return Transitions(*(torch.cat([getattr(p, f) for p in parts]) for f in fields))


class CriticEnsemble(nn.Module):
    """E independent MLPs Q_j(z, A) = w3 . relu(LN(W2 relu(LN(W1 [z, A])))), as batched
    matrix products: ``forward`` returns (E, N)."""

    def __init__(self, inputs: int, hidden: tuple[int, ...], members: int):
        super().__init__()
        sizes = [inputs, *hidden, 1]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
            bound = 1.0 / fan_in**0.5  # nn.Linear's default initialization, per member
            self.weights.append(
                nn.Parameter(torch.empty(members, fan_in, fan_out).uniform_(-bound, bound))
            )
            self.biases.append(
                nn.Parameter(torch.empty(members, 1, fan_out).uniform_(-bound, bound))
            )
        self.norms = nn.ModuleList(nn.LayerNorm(h) for h in hidden)

    def forward(self, features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        x = torch.cat([features, actions], -1).expand(len(self.weights[0]), -1, -1)
        for layer, (weight, bias) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = torch.baddbmm(bias, x, weight)
            if layer < len(self.norms):
                x = torch.relu(self.norms[layer](x))
        return x.squeeze(-1)


def smoothed(chunk: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """TD3's target-policy smoothing: ``chunk`` plus Gaussian noise of std ``TARGET_NOISE``
    clipped to +-``TARGET_NOISE_CLIP``, within [-1, 1] (drawn from ``generator``, or torch's
    own)."""
    noise = torch.randn(chunk.shape, generator=generator, device=chunk.device) * TARGET_NOISE
    return (chunk + noise.clamp(-TARGET_NOISE_CLIP, TARGET_NOISE_CLIP)).clamp(-1, 1)


def bellman_target(
    rewards: torch.Tensor,
    done: torch.Tensor,
    discount: torch.Tensor,
    next_values: torch.Tensor,
) -> torch.Tensor:
    """y = r + (1 - d) * gamma^l * min over the given target members (``next_values``: (S, N))
    of Qbar(z_{t+l}, A')."""
    return rewards + (1.0 - done) * discount * next_values.min(0).values


class Learner:
    """The critics, their target and the optimizers of the critics and the actor head.

    ``head`` maps features to the actor's pre-tanh mean chunk (the encoder is frozen and not
    part of it); its parameters are the ones the actor step changes."""

    def __init__(
        self,
        head: nn.Module,
        feature_dim: int,
        config: SpecialistConfig,
        device: torch.device | str = "cpu",
    ):
        if config.actor not in ACTORS:
            raise ValueError(f"unknown actor objective {config.actor!r}: one of {ACTORS}")
        self.config, self.head = config, head
        # the BC actor's head, frozen (IBRL's reference; set by keep_reference after BC)
        self.reference = copy.deepcopy(head).requires_grad_(False)
        self.critics = CriticEnsemble(
            feature_dim + config.chunk_dim, config.hidden, config.critics
        ).to(device)
        self.target = copy.deepcopy(self.critics).requires_grad_(False)
        self.critic_optimizer = torch.optim.Adam(self.critics.parameters(), lr=config.learning_rate)
        self.actor_optimizer = torch.optim.Adam(head.parameters(), lr=config.learning_rate)
        self.critic_updates = 0  # over the learner's whole life (the warm-up counts them)
        self.reference_picks = 0  # acting chunks that were the reference's (a diagnostic)
        self.generator = torch.Generator(device).manual_seed(config.seed)

    def keep_reference(self) -> None:
        """Freeze the actor's head as it is now (after BC) as the reference actor."""
        self.reference.load_state_dict(self.head.state_dict())

    def mean_chunk(self, features: torch.Tensor) -> torch.Tensor:
        """The actor's chunk: tanh of the head, or with ``residual`` eps the BC reference's
        chunk plus eps * tanh(head - reference), within eps of BC on every command."""
        raw = self.head(features)
        if not self.config.residual:
            return torch.tanh(raw)
        base = self.reference(features)
        return (torch.tanh(base) + self.config.residual * torch.tanh(raw - base)).clamp(-1, 1)

    @torch.no_grad()
    def acting_chunk(self, features: torch.Tensor) -> torch.Tensor:
        """The chunk the specialist executes: the actor's mean chunk, or with ``reference``
        (IBRL) whichever of it and the BC reference's the critics value higher."""
        mean = self.mean_chunk(features)
        if not self.config.reference:
            return mean
        bc = torch.tanh(self.reference(features))
        better = self.critics(features, bc).mean(0) > self.critics(features, mean).mean(0)
        self.reference_picks += int(better.sum())
        return torch.where(better[:, None], bc, mean)

    def critic_loss(self, batch: Transitions) -> torch.Tensor:
        c = self.config
        with torch.no_grad():
            members = torch.randperm(
                c.critics, generator=self.generator, device=self.generator.device
            )
            members = members[: c.target_critics]
            next_actions = smoothed(self.mean_chunk(batch.next_features), self.generator)
            next_values = self.target(batch.next_features, next_actions)[members]
            if c.reference:  # IBRL: the better of the two actors' chunks bootstraps
                bc = smoothed(torch.tanh(self.reference(batch.next_features)), self.generator)
                bc_values = self.target(batch.next_features, bc)[members]
                pick = bc_values.min(0).values > next_values.min(0).values
                next_values = torch.where(pick[None], bc_values, next_values)
            target = bellman_target(batch.rewards, batch.done, batch.discount, next_values)
            if c.mc_bound:  # fmax: an unknown (NaN) return leaves the Bellman target
                target = torch.fmax(target, batch.returns)
        return ((self.critics(batch.features, batch.actions) - target) ** 2).mean()

    def actor_loss(self, batch: Transitions, demo_rows: torch.Tensor) -> torch.Tensor:
        mean = self.mean_chunk(batch.features)
        if self.config.actor == "awac":
            with torch.no_grad():
                q_data = self.critics(batch.features, batch.actions).mean(0)
                advantage = q_data - self.critics(batch.features, mean).mean(0)
                spread = self.config.awac_temperature * advantage.std().clamp_min(1e-6)
                weights = torch.exp(advantage / spread).clamp(max=AWAC_MAX_WEIGHT)
            return (weights * ((mean - batch.actions) ** 2).mean(-1)).mean()
        q = self.critics(batch.features, mean).mean(0)
        loss = -(q / q.abs().mean().detach().clamp_min(1e-6)).mean()
        if self.config.bc_weight and demo_rows.any():
            bc = ((mean[demo_rows] - batch.actions[demo_rows]) ** 2).mean()
            loss = loss + self.config.bc_weight * bc
        return loss

    def critic_step(self, batch: Transitions) -> float:
        loss = self.critic_loss(batch)
        self.critic_optimizer.zero_grad()
        loss.backward()
        self.critic_optimizer.step()
        with torch.no_grad():  # Polyak averaging of the target
            for target, online in zip(
                self.target.parameters(), self.critics.parameters(), strict=True
            ):
                target.lerp_(online, self.config.tau)
        self.critic_updates += 1
        return float(loss.detach())

    def actor_step(self, batch: Transitions, demo_rows: torch.Tensor) -> float:
        loss = self.actor_loss(batch, demo_rows)
        self.actor_optimizer.zero_grad()
        loss.backward()
        self.actor_optimizer.step()
        return float(loss.detach())

    def update(self, batches: Iterator[tuple[Transitions, torch.Tensor]]) -> dict:
        """One learner step: ``utd`` critic steps, then one actor step unless the critic is
        still warming up; returns the losses (``actor`` None during the warm-up)."""
        critic = [self.critic_step(next(batches)[0]) for _ in range(self.config.utd)]
        actor = None
        if self.critic_updates > self.config.warmup_updates:
            actor = self.actor_step(*next(batches))
        return {"critic": float(np.mean(critic)), "actor": actor}


def symmetric_batches(
    demos: Transitions, online: Transitions, size: int, generator: np.random.Generator
) -> Iterator[tuple[Transitions, torch.Tensor]]:
    """RLPD's symmetric sampling: half of every batch from the demonstrations, half from
    online replay (all demonstrations while online replay is empty), with the mask of the
    demonstrations' rows."""
    half = size // 2 if len(online) else size
    mark = torch.arange(size, device=demos.rewards.device) < half
    while True:
        batch = demos.rows(generator.integers(0, len(demos), half))
        if half < size:
            batch = Transitions.cat(
                [batch, online.rows(generator.integers(0, len(online), size - half))]
            )
        yield batch, mark
