"""The compact specialist (fierce_train.rl.specialist, .learner) and one refinement round on the
simulator (fierce_train.rl.refine): the Bellman target with gamma^l and d_t against a hand
computation, frozen features, the critic warm-up, the BC-regularized actor loss, the replay built
from reward tables, BC against the constant-chunk baseline, and a round end to end (run
manifest, snapshot chain, rewards that change with the snapshot, resume)."""

from __future__ import annotations

import json
import re
import shutil
import zipfile
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import torch
from safetensors.torch import load_file, save_file

from fierce_data.errors import FierceError
from fierce_data.hashing import sha256_file
from fierce_data.restore.canonical import CommandLayout
from fierce_data.sim.peg_insert import COMMAND_SCALE
from fierce_train.evaluator.snapshot import load_snapshot
from fierce_train.rl import specialist as specialist_module
from fierce_train.rl.config import RefineConfig, RewardConfig, SpecialistConfig
from fierce_train.rl.learner import Transitions, bellman_target, symmetric_batches
from fierce_train.rl.refine import bc_trajectories, refine
from fierce_train.rl.relabel import relabel
from fierce_train.rl.replay import (
    CommandScale,
    Replay,
    command_scale_of,
    read_rewards,
    returns_to_go,
)
from fierce_train.rl.specialist import NotASpecialistError, Specialist

from .conftest import episodes_of

SCALE = CommandScale(*COMMAND_SCALE)
SMALL = SpecialistConfig(
    image_size=48, hidden=(64, 64), critics=4, batch=16, utd=2, bc_steps=150, warmup_updates=4
)


@pytest.fixture(scope="module")
def rewards(scored_sample, tmp_path_factory) -> Path:
    samples, snapshot, _ = scored_sample
    out = tmp_path_factory.mktemp("specialist") / "rewards"
    relabel(load_snapshot(snapshot), [samples], out)
    return out


def test_the_command_scale_is_what_the_dataset_recorded(scored_sample, tmp_path):
    """The specialist's native units come from the episodes' recorded command convention (cm
    and a -1 open / +1 closed gripper in the sample's source config), equal to what the
    simulator documents; a convention that is not affine per dimension, or two of them in one
    dataset, raise."""
    samples = scored_sample[0]
    assert (
        command_scale_of(samples)
        == SCALE
        == CommandScale((0.01,) * 3 + (0.5,), (0.0,) * 3 + (0.5,))
    )
    dataset = Path(json.loads((samples / "manifest.json").read_text())["dataset"])
    assert command_scale_of(dataset) == SCALE
    convention = json.loads(episodes_of(dataset)["command_convention"][0])
    rotating = {
        **convention,
        "raw_names": ["x", "y", "z", "rx", "ry", "rz", "grip"],
        "raw_dim_kinds": ["position"] * 3 + ["angle"] * 3 + ["gripper"],
        "space": "eef_pose_absolute",
        "rotation": "euler_xyz",
    }
    with pytest.raises(ValueError, match="not a per-dimension affine map"):
        CommandScale.from_layout(CommandLayout.from_convention(rotating))
    mixed = tmp_path / "mixed"
    for split, unit in (("train", "cm"), ("val", "m")):
        (mixed / split).mkdir(parents=True)
        row = {**convention, "position_unit": unit}
        pl.DataFrame({"command_convention": [json.dumps(row)]}).write_parquet(
            mixed / split / "episodes.parquet"
        )
    with pytest.raises(ValueError, match="'command_convention' of its episodes holds 2"):
        command_scale_of(mixed)


def test_the_bellman_target_is_discounted_by_gamma_to_the_l_and_cut_by_d():
    """y = r + (1 - d) * gamma^l * min over the target subset, by hand."""
    done = torch.tensor([0.0, 1.0, 0.0])
    discount = torch.tensor([0.99**8, 0.99**3, 0.99**3])
    reward = torch.tensor([0.1, 1.0, -0.2])
    next_values = torch.tensor([[2.0, 5.0, 3.0], [2.5, 4.0, 1.0]])  # two target members
    target = bellman_target(reward, done, discount, next_values)
    assert target.tolist() == pytest.approx([0.1 + 0.99**8 * 2.0, 1.0, -0.2 + 0.99**3 * 1.0])


def _transitions(n: int, width: int, chunk: int, seed: int = 0) -> Transitions:
    g = torch.Generator().manual_seed(seed)
    return Transitions(
        torch.randn(n, width, generator=g),
        torch.rand(n, chunk, generator=g) * 2 - 1,
        torch.randn(n, generator=g),
        (torch.rand(n, generator=g) < 0.2).float(),
        torch.full((n,), 0.99**8),
        torch.randn(n, width, generator=g),
        torch.where(torch.arange(n) % 3 == 0, torch.nan, torch.randn(n, generator=g) + 1),
    )


@pytest.mark.parametrize("mc_bound", [False, True])
def test_the_critic_loss_regresses_the_hand_computed_target(mc_bound):
    """The learner's critic loss is the ensemble's squared error against r + (1 - d) gamma^l
    min_S Qbar(z', A'), A' the actor's mean chunk at z' plus clipped smoothing noise: with
    the smoothing noise's draw and the subset repeated by hand, the same number. With the
    Monte-Carlo bound the target is max(y, G) where G is known and y where it is not."""
    config = replace(SMALL, critics=3, target_critics=2, mc_bound=mc_bound)
    specialist = Specialist(config)
    learner = specialist.learner
    batch = _transitions(8, specialist.actor.encoder.output_dim, config.chunk_dim)
    state = learner.generator.get_state()
    loss = float(learner.critic_loss(batch).detach())
    learner.generator.set_state(state)
    with torch.no_grad():
        members = torch.randperm(3, generator=learner.generator)[:2]
        mean = learner.mean_chunk(batch.next_features)  # the residual's bound: tested below
        noise = torch.randn(mean.shape, generator=learner.generator) * 0.1
        action = (mean + noise.clamp(-0.3, 0.3)).clamp(-1, 1)
        q_next = learner.target(batch.next_features, action)[members].min(0).values
        y = batch.rewards + (1 - batch.done) * batch.discount * q_next
        if mc_bound:
            known = ~batch.returns.isnan()
            assert known.any() and (batch.returns[known] > y[known]).any()  # the bound bites
            y = torch.where(known, torch.maximum(y, batch.returns.nan_to_num(-1e9)), y)
        expected = float(((learner.critics(batch.features, batch.actions) - y) ** 2).mean())
    assert np.isfinite(loss) and loss == pytest.approx(expected, rel=1e-6)


def test_the_monte_carlo_return_is_summed_by_hand_along_each_trajectory():
    """G_t = r_t + (1 - d_t) gamma^l G_{t+l} in anchor-step order whatever the row order, 0
    after a trajectory's last decision, NaN before a decision without a reward (excluded)."""
    table = pl.DataFrame(
        {
            "trajectory_id": ["b", "a", "a", "b", "a", "c", "c"],
            "anchor_step": [8, 16, 0, 0, 8, 0, 8],
            "reward": [1.0, 2.0, 0.5, -0.5, 0.25, 0.3, None],
            "done": [True, False, False, False, False, False, False],
            "discount": [0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3],
        }
    )
    a16 = 2.0
    a8 = 0.25 + 0.5 * a16
    a0 = 0.5 + 0.7 * a8
    expected = [1.0, a16, a0, -0.5 + 0.6 * 1.0, a8, np.nan, np.nan]
    assert returns_to_go(table) == pytest.approx(expected, nan_ok=True)


def test_with_a_reference_the_better_valued_of_the_bc_and_rl_chunks_acts_and_bootstraps():
    """IBRL: the acting chunk is, per row, whichever of the RL head's and the frozen BC
    reference's mean chunk the critics' mean values higher; the target bootstraps from the
    chunk whose min over the target subset is higher. By hand, with the heads made to differ."""
    config = replace(SMALL, critics=3, target_critics=2, reference=True, residual=0.0)
    specialist = Specialist(config)
    learner = specialist.learner
    with torch.no_grad():
        for parameter in learner.head.parameters():
            parameter.add_(torch.randn(parameter.shape, generator=torch.Generator().manual_seed(3)))
    batch = _transitions(32, specialist.actor.encoder.output_dim, config.chunk_dim)
    with torch.no_grad():
        rl, bc = (
            torch.tanh(learner.head(batch.features)),
            torch.tanh(learner.reference(batch.features)),
        )
        better = learner.critics(batch.features, bc).mean(0) > learner.critics(
            batch.features, rl
        ).mean(0)
    chosen = learner.acting_chunk(batch.features)
    assert 0 < int(better.sum()) < 32  # both kinds of rows: the choice is exercised
    assert learner.reference_picks == int(better.sum())  # counted for the rounds' records
    assert torch.equal(chosen[better], bc[better]) and torch.equal(chosen[~better], rl[~better])
    state = learner.generator.get_state()
    loss = float(learner.critic_loss(batch).detach())
    learner.generator.set_state(state)
    with torch.no_grad():
        members = torch.randperm(3, generator=learner.generator)[:2]

        def smoothed(chunk):
            noise = torch.randn(chunk.shape, generator=learner.generator) * 0.1
            return (chunk + noise.clamp(-0.3, 0.3)).clamp(-1, 1)

        z = batch.next_features
        q_rl = learner.target(z, smoothed(torch.tanh(learner.head(z))))[members].min(0).values
        q_bc = learner.target(z, smoothed(torch.tanh(learner.reference(z))))[members].min(0).values
        y = batch.rewards + (1 - batch.done) * batch.discount * torch.maximum(q_rl, q_bc)
        expected = float(((learner.critics(batch.features, batch.actions) - y) ** 2).mean())
    assert loss == pytest.approx(expected, rel=1e-6)
    plain = Specialist(SMALL).learner
    assert torch.equal(plain.acting_chunk(batch.features), plain.mean_chunk(batch.features))


def test_a_residual_actor_starts_as_bc_and_stays_within_its_bound():
    """With residual eps the chunk is the frozen reference's plus eps * tanh(head - ref): BC
    exactly while the head is BC's, never more than eps from it on any command however far
    the head moves, and the actor step's gradient reaches the head only."""
    config = replace(SMALL, residual=0.2)
    specialist = Specialist(config)
    learner = specialist.learner
    batch = _transitions(64, specialist.actor.encoder.output_dim, config.chunk_dim)
    with torch.no_grad():
        bc = torch.tanh(learner.reference(batch.features))
    assert torch.allclose(learner.mean_chunk(batch.features), bc)
    with torch.no_grad():
        for parameter in learner.head.parameters():
            parameter.mul_(50.0)  # a head pushed far from BC's
    moved = learner.mean_chunk(batch.features).detach()
    assert float((moved - bc).abs().max()) <= 0.2 + 1e-6
    assert float((moved - bc).abs().max()) > 0.1  # and it did move
    learner.actor_loss(batch, torch.arange(64) < 32).backward()
    assert all(p.grad is None for p in learner.reference.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in learner.head.parameters())


def test_the_critic_ensemble_members_are_independent_mlps():
    """Member j of the batched ensemble is the MLP of its own weights, by hand."""
    specialist = Specialist(SMALL)
    critics = specialist.learner.critics
    batch = _transitions(5, specialist.actor.encoder.output_dim, SMALL.chunk_dim)
    values = critics(batch.features, batch.actions)
    assert values.shape == (SMALL.critics, 5)
    x = torch.cat([batch.features, batch.actions], -1)
    j = 2
    h = x
    for layer in range(len(critics.weights)):
        h = h @ critics.weights[layer][j] + critics.biases[layer][j][0]
        if layer < len(critics.norms):
            h = torch.relu(critics.norms[layer](h))
    assert torch.allclose(values[j], h.squeeze(-1), atol=1e-5)


def test_the_replay_holds_the_bootstrap_valid_transitions_in_native_commands(rewards):
    table = pl.read_parquet(sorted(rewards.glob("*/rewards-*.parquet")))
    replay = Replay.from_rewards([rewards], SCALE, SMALL)
    valid = table.filter(pl.col("bootstrap_valid"))
    assert len(replay) == valid.height < table.height  # the sample has excluded transitions
    assert set(replay.transition_ids) == set(valid["transition_id"])
    assert np.array_equal(replay.rewards, valid["reward"].to_numpy().astype(np.float32))
    every = table.with_columns(pl.Series("G", returns_to_go(table))).filter("bootstrap_valid")
    assert np.array_equal(replay.returns, every["G"].to_numpy().astype(np.float32), equal_nan=True)
    assert np.isfinite(replay.returns).any()
    # the first command of each chunk back in the sim's units: metres / 0.01, closedness * 2 - 1
    first = np.array([c[0] for c in valid["chunk"].to_list()])
    expected = np.clip((first - [0, 0, 0, 0.5]) / [0.01, 0.01, 0.01, 0.5], -1, 1)
    assert np.allclose(replay.actions[:, :4], expected, atol=1e-5)
    assert replay.frames.dtype == np.uint8 and replay.frames.shape[1:] == (48, 48, 3)
    # a terminal's next observation is never read (zeros, masked by d = 1)
    terminal = replay.done > 0
    assert terminal.any() and not replay.next_frames[terminal].any()
    assert replay.next_frames[~terminal].any(axis=(1, 2, 3)).all()


def test_symmetric_batches_draw_half_from_the_demonstrations():
    demos = _transitions(20, 6, 4, seed=1)
    online = _transitions(30, 6, 4, seed=2)
    batch, rows = next(symmetric_batches(demos, online, 16, np.random.default_rng(0)))
    assert rows.tolist() == [True] * 8 + [False] * 8
    demo_rewards, online_rewards = set(demos.rewards.tolist()), set(online.rewards.tolist())
    assert all(r in demo_rewards for r in batch.rewards[:8].tolist())
    assert all(r in online_rewards for r in batch.rewards[8:].tolist())
    only, rows = next(symmetric_batches(demos, _transitions(0, 6, 4), 16, np.random.default_rng(0)))
    assert rows.all() and len(only) == 16  # no online data yet: all demonstrations


def test_the_actor_loss_adds_the_bc_term_on_the_demonstrations_rows_only():
    """L = -mean Q / mean|Q| + bc_weight * ||mu - A||^2 on the marked rows, by hand."""
    specialist = Specialist(replace(SMALL, bc_weight=2.0))
    learner = specialist.learner
    batch = _transitions(16, specialist.actor.encoder.output_dim, SMALL.chunk_dim)
    rows = torch.arange(16) < 8
    loss = float(learner.actor_loss(batch, rows).detach())
    with torch.no_grad():
        mean = learner.mean_chunk(batch.features)
        q = learner.critics(batch.features, mean).mean(0)
        bc = ((mean[:8] - batch.actions[:8]) ** 2).mean()
        expected = float(-(q / q.abs().mean()).mean() + 2.0 * bc)
    assert loss == pytest.approx(expected, rel=1e-5)
    none = float(learner.actor_loss(batch, torch.zeros(16, dtype=torch.bool)).detach())
    assert none == pytest.approx(float(-(q / q.abs().mean()).mean()), rel=1e-5)


def test_the_awac_actor_regresses_onto_the_batch_chunks_weighted_by_their_advantage():
    """awac: L = mean_i min(exp(A_i / (T std A)), 20) ||mu(z_i) - A_i||^2 with
    A_i = Q(z_i, A_i) - Q(z_i, mu(z_i)) (the critics' means), by hand; its gradient reaches the
    head only (the critics give weights, not a gradient), and an unknown objective is refused."""
    specialist = Specialist(replace(SMALL, actor="awac", awac_temperature=0.5))
    learner = specialist.learner
    batch = _transitions(16, specialist.actor.encoder.output_dim, SMALL.chunk_dim)
    loss = learner.actor_loss(batch, torch.arange(16) < 8)
    with torch.no_grad():
        mean = learner.mean_chunk(batch.features)
        q_data = learner.critics(batch.features, batch.actions).mean(0)
        q_mean = learner.critics(batch.features, mean).mean(0)
        advantage = (q_data - q_mean).numpy().astype(np.float64)
        weights = np.minimum(np.exp(advantage / (0.5 * advantage.std(ddof=1))), 20.0)
        squared = ((mean - batch.actions) ** 2).mean(-1).numpy()
    assert float(loss.detach()) == pytest.approx(float((weights * squared).mean()), rel=1e-4)
    assert weights.std() > 0  # the rows are weighted, not averaged
    loss.backward()
    assert all(p.grad is None for p in learner.critics.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in learner.head.parameters())
    with pytest.raises(ValueError, match="unknown actor objective 'sac'"):
        Specialist(replace(SMALL, actor="sac"))


def test_the_features_are_the_encoders_output_and_the_replay_reads_them(rewards):
    """Frozen features: transitions() holds exactly the encoder's output (eval mode) for every
    frame and next frame, and the learner's steps leave the encoder as BC left it."""
    replay = Replay.from_rewards([rewards], SCALE, SMALL)
    specialist = Specialist(SMALL)
    specialist.behaviour_clone(replay, 5)
    found = specialist.transitions(replay)
    specialist.policy.eval()
    with torch.no_grad():
        images = torch.from_numpy(replay.frames).permute(0, 3, 1, 2).float() / 127.5 - 1
        observation = {
            "observation.image": images,
            "observation.state": torch.from_numpy(replay.states),
        }
        direct = specialist.actor.encoder(observation)
    assert torch.allclose(found.features, direct, atol=1e-5)
    assert torch.equal(found.actions, torch.from_numpy(replay.actions))
    encoder = {k: v.clone() for k, v in specialist.actor.encoder.state_dict().items()}
    batches = symmetric_batches(found, found, 16, np.random.default_rng(0))
    stats = [specialist.update(batches) for _ in range(6)]
    assert stats[-1]["actor"] is not None  # past the warm-up: the head was updated
    after = specialist.actor.encoder.state_dict()
    assert all(torch.equal(after[k], v) for k, v in encoder.items())


def test_the_critic_warm_up_leaves_the_actor_unchanged(rewards):
    """The first warmup_updates critic updates change the critics and nothing of the actor;
    the first learner step after them changes the actor's head."""
    replay = Replay.from_rewards([rewards], SCALE, SMALL)
    specialist = Specialist(replace(SMALL, warmup_updates=6, utd=2))
    specialist.behaviour_clone(replay, 5)
    actor = {k: v.clone() for k, v in specialist.actor.state_dict().items()}
    critics = {k: v.clone() for k, v in specialist.learner.critics.state_dict().items()}
    found = specialist.transitions(replay)
    batches = symmetric_batches(found, found, 16, np.random.default_rng(0))
    stats = [specialist.update(batches) for _ in range(3)]  # 6 critic updates
    assert [s["actor"] for s in stats] == [None, None, None]
    assert all(torch.equal(v, actor[k]) for k, v in specialist.actor.state_dict().items())
    moved = specialist.learner.critics.state_dict()
    assert any(not torch.equal(moved[k], v) for k, v in critics.items())
    assert specialist.update(batches)["actor"] is not None
    after = specialist.actor.state_dict()
    assert any(not torch.equal(after[k], v) for k, v in actor.items())


def test_collection_noise_is_a_fixed_std_around_the_mean_chunk(rewards):
    """act's noise: 0 is the mean chunk; s > 0 adds N(0, s^2) to every command, clipped."""
    replay = Replay.from_rewards([rewards], SCALE, SMALL)
    specialist = Specialist(SMALL)
    frame, state = replay.frames[0], replay.states[0]
    mean = specialist.act(frame, state)
    assert np.array_equal(specialist.act(frame, state, 0.0), mean)
    torch.manual_seed(0)
    chunks = np.stack([specialist.act(frame, state, 0.1) for _ in range(300)])
    inside = (np.abs(mean) < 0.6)[None].repeat(300, 0)  # commands the clip does not reach
    assert (chunks - mean)[inside].std() == pytest.approx(0.1, rel=0.1)
    assert np.abs(chunks).max() <= 1.0


def test_behaviour_cloning_beats_the_constant_chunk_on_held_out_demonstrations(rewards):
    train = Replay.from_rewards([rewards], SCALE, SMALL, pl.col("split") == "train")
    held = Replay.from_rewards([rewards], SCALE, SMALL, pl.col("split") == "test")
    specialist = Specialist(SMALL)
    losses = specialist.behaviour_clone(train)
    chunks = np.stack([specialist.act(f, s) for f, s in zip(held.frames, held.states, strict=True)])
    bc = float(((chunks.reshape(len(held), -1) - held.actions) ** 2).mean())
    constant = float(((held.actions - train.actions.mean(0)) ** 2).mean())
    assert losses[-1] < losses[0]
    assert bc < constant, (bc, constant)
    # the learner runs on the same replay: losses are finite
    batches = symmetric_batches(
        specialist.transitions(train), specialist.transitions(held), 16, np.random.default_rng(1)
    )
    stats = [specialist.update(batches) for _ in range(3)]
    assert all(np.isfinite(v) for s in stats for v in s.values() if v is not None)


class _Touch:
    """Unpickling it creates ``marker``: what a crafted checkpoint runs in place of this."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def _perturbed(config: SpecialistConfig) -> Specialist:
    """A specialist whose weights are not a fresh one's of the same seed (so that a load that
    restored nothing would not pass for one that restored everything)."""
    specialist = Specialist(config)
    generator = torch.Generator().manual_seed(1)
    learner = specialist.learner
    with torch.no_grad():
        for module in (specialist.policy, learner.critics, learner.target):
            for parameter in module.parameters():
                parameter.add_(torch.randn(parameter.shape, generator=generator))
    learner.critic_updates = 1234
    return specialist


def _ties(specialist: Specialist) -> list[list[str]]:
    """The checkpoint keys that name one tensor (lerobot's shared parameters), grouped."""
    groups = defaultdict(list)
    for key, value in specialist._state().items():
        groups[value.untyped_storage().data_ptr()].append(key)
    return sorted(sorted(g) for g in groups.values() if len(g) > 1)


def test_a_pickled_checkpoint_is_refused_without_being_unpickled(tmp_path):
    """An earlier version's ``specialist.pt`` is a pickle, which runs code when loaded: a
    crafted one is refused by name and never opened; an empty or absent directory is the same
    error. Saving over it replaces it with the safetensors checkpoint."""
    old, marker = tmp_path / "old", tmp_path / "unpickled"
    old.mkdir()
    torch.save({"config": SMALL.to_dict(), "policy": _Touch(marker)}, old / "specialist.pt")
    with pytest.raises(NotASpecialistError) as refused:
        Specialist.load(old)
    assert isinstance(refused.value, FierceError)
    assert str(refused.value).startswith(f"{old}: not a specialist checkpoint of this version")
    assert "specialist.pt" in str(refused.value)
    assert not marker.exists()
    for directory in (tmp_path / "empty", tmp_path / "absent"):
        if directory.name == "empty":
            directory.mkdir()
        with pytest.raises(NotASpecialistError, match=rf"^{re.escape(str(directory))}: not a "):
            Specialist.load(directory)
    Specialist(SMALL).save(old)
    assert sorted(p.name for p in old.iterdir()) == ["specialist.json", "specialist.safetensors"]
    assert Specialist.load(old).config == SMALL and not marker.exists()


def test_a_checkpoint_is_safetensors_and_json_and_loads_back_every_tensor(tmp_path):
    """save writes two files, read with safetensors and json alone (no pickle), every tensor
    of policy, critics, target and the critic-update count under its prefixed key; load restores
    each exactly, the parameters lerobot ties still tied, and the config, overrides replacing
    its fields."""
    config = replace(SMALL, bc_weight=3.0, seed=5)
    specialist = _perturbed(config)
    specialist.save(tmp_path)
    files = sorted(tmp_path.iterdir())
    assert [f.name for f in files] == ["specialist.json", "specialist.safetensors"]
    assert not any(zipfile.is_zipfile(f) for f in files)  # torch.save's pickle archive
    card = json.loads((tmp_path / "specialist.json").read_text())
    assert card["config"] == json.loads(json.dumps(config.to_dict()))
    assert (card["format"], card["version"]) == ("fierce-specialist", 2)
    tensors = load_file(tmp_path / "specialist.safetensors")
    expected = specialist._state()
    assert tensors.keys() == expected.keys()
    parts = {"policy", "critics", "target", "reference", "critic_updates"}
    assert {k.split(".")[0] for k in tensors} == parts
    assert all(torch.equal(tensors[k], v) for k, v in expected.items())
    assert _ties(specialist)  # the encoders lerobot shares, written as copies of their own

    loaded = Specialist.load(tmp_path, bc_weight=0.5)
    assert loaded.config == replace(config, bc_weight=0.5) and loaded.learner.critic_updates == 1234
    restored = loaded._state()
    assert restored.keys() == expected.keys()
    assert all(torch.equal(restored[k], v) for k, v in expected.items())
    assert _ties(loaded) == _ties(specialist)
    frame, state = np.full((48, 48, 3), 90, np.uint8), np.zeros(4, np.float32)
    assert np.array_equal(loaded.act(frame, state), specialist.act(frame, state))


def test_a_checkpoint_whose_tensors_are_not_its_configs_is_refused_naming_the_file(tmp_path):
    """A tensor missing, one of another shape (stored, or by a shape-changing override), or a
    weights file that is not the one the card records: the same error, naming the file."""
    good = tmp_path / "good"
    Specialist(SMALL).save(good)
    tensors = load_file(good / "specialist.safetensors")
    key = next(k for k in tensors if k.startswith("critics."))
    variants = {
        "missing": ({k: v for k, v in tensors.items() if k != key}, rf"missing: \['{key}'\]"),
        "shape": ({**tensors, "critic_updates": torch.zeros(2)}, r"'critic_updates' is .*\(2,\)"),
    }
    for name, (changed, match) in variants.items():
        directory = shutil.copytree(good, tmp_path / name)
        weights = directory / "specialist.safetensors"
        save_file(changed, weights)
        card = json.loads((directory / "specialist.json").read_text())
        card["weights_sha256"] = sha256_file(weights)  # a consistent pair of the wrong tensors
        (directory / "specialist.json").write_text(json.dumps(card))
        with pytest.raises(NotASpecialistError, match=rf"^{re.escape(str(weights))}: .*{match}"):
            Specialist.load(directory)
    weights = re.escape(str(good / "specialist.safetensors"))
    with pytest.raises(NotASpecialistError, match=rf"^{weights}: .*tensor .* the config's"):
        Specialist.load(good, hidden=(32, 32))
    replaced = shutil.copytree(good, tmp_path / "replaced")
    save_file(tensors, replaced / "specialist.safetensors", metadata={"other": "bytes"})
    weights = re.escape(str(replaced / "specialist.safetensors"))
    with pytest.raises(NotASpecialistError, match=rf"^{weights}: .*sha256"):
        Specialist.load(replaced)


def test_a_failed_save_leaves_the_checkpoint_before_it_and_no_temporary_file(tmp_path, monkeypatch):
    """Each file is written under a temporary name and renamed: a write that fails leaves
    the previous checkpoint as it was, loadable, and nothing beside it."""
    specialist = Specialist(SMALL)
    specialist.save(tmp_path)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}

    def broken(tensors, filename, metadata=None):
        Path(filename).write_bytes(b"half a file")
        raise OSError("disk full")

    monkeypatch.setattr(specialist_module, "save_file", broken)
    with pytest.raises(OSError, match="disk full"):
        _perturbed(SMALL).save(tmp_path)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
    assert Specialist.load(tmp_path).config == SMALL


@pytest.mark.sim
def test_the_cli_runs_a_round_with_the_options_given(scored_sample, tmp_path):
    from typer.testing import CliRunner

    from cli.main import app

    samples, snapshot, _ = scored_sample
    run = tmp_path / "run"
    options = ["--demos", str(samples), "--snapshot", str(snapshot), "--rounds", "1"]
    options += ["--rollouts", "2", "--demo-count", "5", "--updates-per-decision", "0.05"]
    options += ["--bc-steps", "10", "--beta", "0.25", "--frozen-evaluator"]
    options += ["--bc-cache", str(tmp_path / "bc"), "--collect-noise", "0.5"]
    options += ["--actor", "awac", "--mc-bound", "--device", "cpu"]
    result = CliRunner().invoke(app, ["rl", "refine", str(run), *options])
    assert result.exit_code == 0, result.output
    manifest = json.loads((run / "run.json").read_text())
    config = manifest["config"]
    assert (config["rollouts_per_round"], config["demos"], config["rounds"]) == (2, 5, 1)
    assert config["specialist"]["bc_steps"] == 10 and config["reward"]["beta"] == 0.25
    assert config["collect_noise"] == 0.5 and config["specialist"]["actor"] == "awac"
    assert config["specialist"]["mc_bound"]
    zero, one = manifest["rounds"]
    assert zero["device"] == one["device"] == "cpu"
    assert len(zero["demo_trajectories"]) == 5 and one["rollouts"] == 2
    assert not zero["bc_from_cache"] and len(list((tmp_path / "bc").iterdir())) == 1
    assert one["snapshot_id"] == zero["snapshot_id"] == load_snapshot(snapshot).id  # frozen
    assert "round 1: " in result.output and str(run / "run.json") in result.output


@pytest.mark.sim
def test_one_refinement_round_end_to_end(scored_sample, tmp_path):
    samples, snapshot, _ = scored_sample
    config = RefineConfig(
        rounds=1,
        rollouts_per_round=3,
        demos=10,
        updates_per_decision=0.05,
        specialist=SpecialistConfig(image_size=48, hidden=(64, 64), critics=4, bc_steps=20),
    )
    run = tmp_path / "run"
    manifest = refine(run, samples, snapshot, config)
    assert json.loads((run / "run.json").read_text()) == manifest
    zero, one = manifest["rounds"]
    assert zero["snapshot_id"] == load_snapshot(snapshot).id
    assert len(zero["demo_trajectories"]) == 10
    # the round's logs went through restore and label: 3 rollouts of its own policy
    episodes = episodes_of(Path(one["dataset"]))
    assert episodes.height == 3 and set(episodes["policy_id"]) == {one["policy_id"]}
    assert one["rollouts"] == 3 and sum(one["terminations"].values()) == 3
    # the snapshot chain: refreshed from round 0's, frozen, versioned
    frozen = load_snapshot(Path(one["snapshot"]))
    assert frozen.id == one["snapshot_id"] != zero["snapshot_id"]
    assert one["parent_snapshot_id"] == zero["snapshot_id"]
    assert frozen.card["stage"] in ("refresh", "calibrate")
    chain = frozen.card["parent_snapshot"]
    if frozen.card["stage"] == "calibrate":
        chain = load_snapshot(run / "round-001" / "snapshot-refresh").card["parent_snapshot"]
    assert chain == zero["snapshot_id"]
    # the whole replay relabelled by the new snapshot: the demonstrations' rewards changed
    before = pl.read_parquet(sorted(Path(zero["rewards"]).glob("*/rewards-*.parquet")))
    after = pl.read_parquet(sorted(Path(one["rewards"]).glob("*/rewards-*.parquet")))
    assert json.loads((Path(one["rewards"]) / "manifest.json").read_text())["snapshot_id"] == (
        frozen.id
    )
    joined = before.join(after, on="transition_id", suffix="_new")
    assert joined.height == before.height  # every demonstration transition, relabelled
    assert not np.allclose(
        joined["reward"].drop_nulls().to_numpy(), joined["reward_new"].drop_nulls().to_numpy()
    )
    assert after.height == before.height + one["decisions"]
    assert one["updates"] == round(0.05 * one["decisions"]) and one["losses"]
    assert Specialist.load(Path(one["specialist"])).config.image_size == 48
    # a finished run resumes without redoing a round
    weights = Path(one["specialist"]) / "specialist.safetensors"
    stamp = weights.stat().st_mtime_ns
    assert refine(run, samples, snapshot, config) == manifest
    assert weights.stat().st_mtime_ns == stamp


def test_filtered_bc_fits_the_demonstrations_and_every_collected_success():
    table = pl.DataFrame(
        {
            "trajectory_id": ["d1", "d1", "d2", "a", "b", "b", "c", "e"],
            "policy_id": ["demo", "demo", "demo", "r1", "r1", "r1", "r2", "other"],
            "outcome": [1, 1, 1, 1, 0, 0, 1, 1],
        }
    )
    assert bc_trajectories(table, ["d1", "d2"], ["r1", "r2"]) == ["d1", "d2", "a", "c"]
    assert bc_trajectories(table, ["d1"], []) == ["d1"]  # another policy's success is not ours


@pytest.mark.sim
def test_a_filtered_bc_round_continues_bc_on_demos_and_successes(scored_sample, tmp_path):
    """No RL update; the round's actor is exactly round 0's continued by refit_steps BC steps,
    batches seeded by the round, on what bc_trajectories picks from the round's replay: not
    the previous actor left as it was."""
    samples, snapshot, _ = scored_sample
    config = RefineConfig(
        rounds=1,
        rollouts_per_round=3,
        demos=10,
        refresh_evaluator=False,
        learner="filtered-bc",
        refit_steps=15,
        specialist=replace(SMALL, bc_steps=20),
    )
    zero, one = refine(tmp_path / "run", samples, snapshot, config)["rounds"]
    assert one["updates"] == 0 and "losses" in one and one["bc_loss"]
    table = read_rewards([Path(one["rewards"])])
    expected = bc_trajectories(table, zero["demo_trajectories"], [one["policy_id"]])
    assert one["bc_trajectories"] == expected and expected[:10] == zero["demo_trajectories"]
    fit = Specialist.load(Path(zero["specialist"]))
    replay = Replay.from_table(
        table, command_scale_of(samples), fit.config, pl.col("trajectory_id").is_in(expected)
    )
    losses = fit.behaviour_clone(replay, 15, seed=1)  # seed * 1000 + round
    assert len(losses) == 15
    saved = Specialist.load(Path(one["specialist"]))
    before = Specialist.load(Path(zero["specialist"]))
    for name, value in fit.policy.state_dict().items():
        assert torch.equal(saved.policy.state_dict()[name], value), name
    assert any(
        not torch.equal(before.policy.state_dict()[n], v)
        for n, v in fit.policy.state_dict().items()
    )


@pytest.mark.sim
def test_runs_sharing_a_bc_cache_start_from_the_same_fit(scored_sample, tmp_path):
    """The first run fits BC and stores it; a run of another reward condition and learner
    settings BC does not read loads it, with the same weights, losses and evaluation, under
    its own config; another seed is another fit."""
    samples, snapshot, _ = scored_sample
    config = RefineConfig(
        rounds=0, demos=10, eval_episodes=2, specialist=replace(SMALL, bc_steps=20)
    )
    cache = tmp_path / "bc"
    fitted = refine(tmp_path / "a", samples, snapshot, config, bc_cache=cache)["rounds"][0]
    other_learner = replace(config.specialist, warmup_updates=7, bc_weight=1.0, reference=True)
    other_reward = replace(
        config, reward=RewardConfig(beta=0.0, alpha=0.0), specialist=other_learner
    )
    loaded = refine(tmp_path / "b", samples, snapshot, other_reward, bc_cache=cache)["rounds"][0]
    assert (fitted["bc_from_cache"], loaded["bc_from_cache"]) == (False, True)
    assert fitted["rewards"] != loaded["rewards"] and len(list(cache.iterdir())) == 1
    weights = [
        load_file(Path(r["specialist"]) / "specialist.safetensors") for r in (fitted, loaded)
    ]
    assert weights[0].keys() == weights[1].keys()
    assert {k.split(".")[0] for k in weights[0]} == {
        "policy",
        "critics",
        "target",
        "reference",
        "critic_updates",
    }
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    assert fitted["bc_loss"] == loaded["bc_loss"]
    assert Specialist.load(Path(loaded["specialist"])).config == other_learner
    reseeded = refine(tmp_path / "c", samples, snapshot, replace(config, seed=1), bc_cache=cache)
    assert not reseeded["rounds"][0]["bc_from_cache"] and len(list(cache.iterdir())) == 2


@pytest.mark.sim
def test_an_oracle_round_learns_from_the_simulators_reward(scored_sample, tmp_path):
    """With an oracle coefficient the learner's rewards are the simulator's (each round's and
    the demonstrations' sidecars, as restore recorded them): the round's returns by outcome
    are those of oracle_rewards on its reward table, not the evaluator's; the critic warm-up
    leaves the BC actor as it was; more rounds extend the finished run, another config is
    refused."""
    from fierce_train.rl.oracle import oracle_rewards, recorded_sidecars
    from fierce_train.rl.refine import RefineError

    samples, snapshot, _ = scored_sample
    config = RefineConfig(
        rounds=1,
        rollouts_per_round=2,
        demos=10,
        updates_per_decision=0.5,
        refresh_evaluator=False,
        reward=RewardConfig(oracle=0.01, alpha=0.0, beta=0.0),
        specialist=replace(SMALL, bc_steps=20, warmup_updates=10_000),
    )
    run = tmp_path / "run"
    zero, one = refine(run, samples, snapshot, config)["rounds"]
    table = read_rewards([Path(one["rewards"])])
    demo_dataset = Path(json.loads((samples / "manifest.json").read_text())["dataset"])
    sidecars = recorded_sidecars(demo_dataset, Path(one["dataset"]))
    oracle = oracle_rewards(table, sidecars, 0.01, 1.0, 0.99)
    online = oracle.filter(pl.col("policy_id") == one["policy_id"])
    by_outcome = one["replay"]["return_by_outcome"]
    for name, outcome in (("success", 1), ("failure", 0)):
        sums = (
            online.filter(pl.col("outcome") == outcome)
            .group_by("trajectory_id")
            .agg(pl.col("reward").sum())
        )
        assert by_outcome[name]["trajectories"] == sums.height
        if sums.height:
            assert by_outcome[name]["mean"] == pytest.approx(sums["reward"].mean(), rel=1e-5)
    assert not np.allclose(
        oracle["reward"].drop_nulls().to_numpy(), table["reward"].drop_nulls().to_numpy()
    )
    assert one["losses"]["actor_steps"] == 0  # still warming up: the actor is BC's
    before, after = (Specialist.load(Path(r["specialist"])) for r in (zero, one))
    assert all(
        torch.equal(after.actor.state_dict()[k], v) for k, v in before.actor.state_dict().items()
    )
    assert set(one["seconds"]) >= {"collect", "relabel", "update", "evaluation"}
    with pytest.raises(RefineError, match="another config"):
        refine(run, samples, snapshot, replace(config, demos=9))
    # a run recorded before a field existed resumes at the field's default, and only there
    manifest = json.loads((run / "run.json").read_text())
    del manifest["config"]["specialist"]["mc_bound"]
    (run / "run.json").write_text(json.dumps(manifest))
    assert refine(run, samples, snapshot, config)["rounds"][1] == one
    with pytest.raises(RefineError, match="another config"):
        refine(
            run,
            samples,
            snapshot,
            replace(config, specialist=replace(config.specialist, mc_bound=True)),
        )
    stale = run / "round-002" / "logs" / "rollout-000"  # a round killed before it was recorded
    stale.mkdir(parents=True)
    longer = refine(run, samples, snapshot, replace(config, rounds=2))
    assert len(longer["rounds"]) == 3 and longer["rounds"][1] == one
