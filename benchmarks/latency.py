"""Observation -> action latency of the deployed specialist beside a large generalist-style
policy, in one process (the paper's Table "Policy success and end-to-end latency").

One query is what a robot's control loop pays per decision: decode the camera's JPEG, resize
and normalize it, run the model on it and the proprio state, and get the chunk of H commands
back as numbers (on CUDA the clock waits for the device). Both models answer the same
queries: the logged frames and states of the demonstrations' decisions, in turn.

* **specialist** - :class:`fierce_train.rl.specialist.Specialist` as deployed (its actor: lerobot's
  small CNN encoder, the state, the MLP head; the mean chunk), BC-trained on the
  demonstrations (``--bc-steps``);
* **generalist** - lerobot's ACT (ResNet-18 backbone, transformer encoder-decoder, a chunk of
  H), trained on the same demonstrations for ``--act-steps`` steps. Nothing is downloaded: its
  backbone starts from random weights, so its actions are no generalist's, but the network a
  query runs through is ACT's; training it only proves it is a working policy of the same
  inputs and outputs.

Per model and task: ``--warmup`` queries untimed, then ``--queries`` timed; P50 / P95 / P99 in
milliseconds, the mean of per-task P95 (the paper's aggregate: per-task percentiles averaged,
not pooled queries) and the specialist / generalist ratio of that mean. The bundled simulator
has one task, so its mean is that task's P95.

    .venv/bin/python benchmarks/latency.py [--samples DIR] [--device auto]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import cv2
import numpy as np
import polars as pl
import torch


def _queries(samples: Path, limit: int) -> list[tuple[bytes, np.ndarray, str]]:
    """(JPEG, state, task) of the demonstrations' decisions, in sample order."""
    files = sorted(samples.glob("*/samples-*.parquet"))
    rows = (
        pl.read_parquet(files, columns=["sample_kind", "frames", "window_states", "task"])
        .filter(pl.col("sample_kind") == "window", pl.col("window_states").is_not_null())
        .head(limit)
    )
    return [
        (r["frames"][-1], np.asarray(r["window_states"][-1], np.float32), r["task"])
        for r in rows.iter_rows(named=True)
    ]


def _decode(jpeg: bytes, size: int) -> np.ndarray:
    image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    image = cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def build_act(horizon: int, action_dim: int, state_dim: int, size: int, device: str):
    from lerobot.configs import FeatureType, PolicyFeature
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy

    config = ACTConfig(
        input_features={
            "observation.image": PolicyFeature(type=FeatureType.VISUAL, shape=(3, size, size)),
            "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(state_dim,)),
        },
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(action_dim,))},
        chunk_size=horizon,
        n_action_steps=horizon,
        pretrained_backbone_weights=None,  # nothing downloaded
        device=device,
    )
    return ACTPolicy(config).to(device)


def train_act(policy, replay, steps: int, device: str, seed: int = 0) -> list[float]:
    """ACT's own objective (L1 on the chunk, with its VAE) on the demonstrations."""
    from fierce_train.rl.replay import preprocess

    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-4)
    generator = np.random.default_rng(seed)
    horizon = policy.config.chunk_size
    policy.train()
    losses = []
    for _ in range(steps):
        rows = generator.integers(0, len(replay), 16)
        batch = {
            "observation.image": preprocess(replay.frames[rows]).to(device),
            "observation.state": torch.from_numpy(replay.states[rows]).to(device),
            "action": torch.from_numpy(replay.actions[rows])
            .view(len(rows), horizon, -1)
            .to(device),
            "action_is_pad": torch.zeros(len(rows), horizon, dtype=torch.bool, device=device),
        }
        loss, _ = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))
    policy.eval()
    return losses


def time_queries(answer, queries, warmup: int, timed: int, device: str) -> np.ndarray:
    """Milliseconds of ``timed`` queries after ``warmup`` untimed ones (queries in turn)."""
    cuda = device.startswith("cuda")
    times = []
    for i in range(warmup + timed):
        jpeg, state, _ = queries[i % len(queries)]
        start = time.perf_counter()
        chunk = answer(jpeg, state)
        if cuda:
            torch.cuda.synchronize()
        assert np.isfinite(chunk).all()
        if i >= warmup:
            times.append((time.perf_counter() - start) * 1e3)
    return np.asarray(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--samples", type=Path, help="demonstration samples (default: the demo)")
    parser.add_argument("--device", default="auto")
    parser.add_argument("--warmup", type=int, default=50)
    parser.add_argument("--queries", type=int, default=1000)
    parser.add_argument("--bc-steps", type=int, default=200)
    parser.add_argument("--act-steps", type=int, default=200)
    parser.add_argument("--act-image-size", type=int, default=96)
    args = parser.parse_args()
    from fierce_train.evaluator.config import TrainConfig
    from fierce_train.evaluator.snapshot import load_snapshot
    from fierce_train.evaluator.stages import model_config_for, train_general
    from fierce_train.rl.config import SpecialistConfig
    from fierce_train.rl.relabel import relabel
    from fierce_train.rl.replay import Replay, command_scale_of
    from fierce_train.rl.specialist import Specialist

    device = args.device
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    work = Path(tempfile.mkdtemp(prefix="fierce-latency-"))
    samples = args.samples
    if samples is None:
        from fierce_data.demo import run_demo

        samples = run_demo(work / "demo").samples
    # the demonstrations as a replay (any snapshot gives their frames, states and chunks)
    train_general(
        samples, work / "snapshot", TrainConfig(epochs=1), model_config_for(samples, image_size=32)
    )
    relabel(load_snapshot(work / "snapshot"), [samples], work / "rewards")
    scale = command_scale_of(samples)
    specialist = Specialist(SpecialistConfig(bc_steps=args.bc_steps))
    size = specialist.config.image_size
    demos = Replay.from_rewards(
        [work / "rewards"], scale, specialist.config, pl.col("outcome") == 1
    )
    specialist.behaviour_clone(demos)
    specialist.policy.to(device)

    act_size = args.act_image_size
    act_demos = Replay.from_rewards(
        [work / "rewards"],
        scale,
        SpecialistConfig(image_size=act_size),
        pl.col("outcome") == 1,
    )
    generalist = build_act(8, 4, specialist.config.state_dim, act_size, device)
    act_losses = train_act(generalist, act_demos, args.act_steps, device)
    from fierce_train.rl.replay import preprocess

    def specialist_answer(jpeg, state):
        return specialist.act(_decode(jpeg, size), state)

    @torch.no_grad()
    def generalist_answer(jpeg, state):
        batch = {
            "observation.image": preprocess(_decode(jpeg, act_size)[None]).to(device),
            "observation.state": torch.as_tensor(state, device=device)[None],
        }
        return generalist.predict_action_chunk(batch)[0].cpu().numpy()

    queries = _queries(samples, 2000)
    tasks = sorted({q[2] for q in queries})
    models = {"specialist": specialist_answer, "generalist (ACT)": generalist_answer}
    params = {
        "specialist": sum(p.numel() for p in specialist.policy.actor.parameters()),
        "generalist (ACT)": sum(p.numel() for p in generalist.parameters()),
    }
    table = {}
    for name, answer in models.items():
        per_task = {}
        for task in tasks:
            mine = [q for q in queries if q[2] == task]
            ms = time_queries(answer, mine, args.warmup, args.queries, device)
            per_task[task] = {p: float(np.percentile(ms, p)) for p in (50, 95, 99)}
        table[name] = per_task
    threads = torch.get_num_threads()
    print(
        f"device {device} ({threads} torch threads); {args.warmup} warm-up + {args.queries} "
        f"timed queries per task; ACT trained {args.act_steps} steps "
        f"(L1+KL {act_losses[0]:.3f} -> {act_losses[-1]:.3f})"
    )
    print(f"{'model':<18} {'params':>10} {'task':<44} {'P50 ms':>8} {'P95 ms':>8} {'P99 ms':>8}")
    mean_p95 = {}
    for name, per_task in table.items():
        for task, p in per_task.items():
            print(
                f"{name:<18} {params[name]:>10,} {task[:44]:<44} "
                f"{p[50]:>8.2f} {p[95]:>8.2f} {p[99]:>8.2f}"
            )
        mean_p95[name] = float(np.mean([p[95] for p in per_task.values()]))
    ratio = mean_p95["specialist"] / mean_p95["generalist (ACT)"]
    print(
        f"mean of per-task P95: specialist {mean_p95['specialist']:.2f} ms, generalist "
        f"{mean_p95['generalist (ACT)']:.2f} ms; ratio specialist / generalist {ratio:.3f}"
    )


if __name__ == "__main__":
    main()
