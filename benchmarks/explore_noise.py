"""How the exploration noise of collection changes what the BC specialist achieves (issue 18:
why no collected rollout succeeded in the learning-curve grid).

From a ``specialist_curves.py`` work directory: each seed's BC checkpoint (round 0 of its
``sparse`` run), rolled out on that seed's evaluation tasks (the grid's, ``EVAL_SEED + seed``)
with chunks tanh(mean + s * std * noise): s = 0 is the mean chunk the evaluation uses, s = 1
the actor's fitted distribution, which the refinement rounds sample when they collect.

    .venv/bin/python benchmarks/explore_noise.py --workdir DIR [--scales 0,0.3,1] [--episodes 20]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")


def successes(specialist, seed: int, scale: float, episodes: int) -> int:
    """Successes of ``episodes`` rollouts on the evaluation tasks of ``seed`` with the std of
    the actor's distribution scaled by ``scale``."""
    import cv2
    import torch

    from fierce_data.sim.peg_insert import CorpusSpec, PegInsertSim, PolicySpec, run_rollout
    from fierce_train.refine import EVAL_SEED
    from fierce_train.specialist import IMAGE, STATE, _distribution, preprocess

    size, config = specialist.config.image_size, specialist.config
    specialist.policy.eval()

    @torch.no_grad()
    def act(frame, state):
        if frame.shape[:2] != (size, size):
            frame = cv2.resize(frame, (size, size), interpolation=cv2.INTER_AREA)
        observation = {
            IMAGE: preprocess(frame[None]),
            STATE: torch.as_tensor(state, dtype=torch.float32)[None],
        }
        mean, std = _distribution(specialist.policy.actor, observation)
        chunk = torch.tanh(mean + scale * std * torch.randn_like(std))[0]
        return chunk.view(config.horizon, config.action_dim).numpy()

    spec = CorpusSpec(
        seed=EVAL_SEED + seed, rollouts=episodes, image_size=64, interventions=(), unverified=()
    )
    sim = PegInsertSim(spec.image_size, spec.seed)
    torch.manual_seed(seed)
    policy = PolicySpec("explore-probe", 0, noise=0.0)
    ends = [run_rollout(sim, spec, i, planner=(policy, act)).termination for i in range(episodes)]
    return ends.count("success")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workdir", type=Path, required=True)
    parser.add_argument("--scales", default="0,0.3,1")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seeds", type=int, default=3)
    args = parser.parse_args()
    import torch

    from fierce_train.specialist import Specialist

    torch.set_num_threads(1)
    scales = [float(s) for s in args.scales.split(",")]
    table = {}
    for seed in range(args.seeds):
        run = json.loads((args.workdir / "runs" / f"sparse-seed{seed}" / "run.json").read_text())
        specialist = Specialist.load(Path(run["rounds"][0]["specialist"]))
        table[seed] = [successes(specialist, seed, s, args.episodes) for s in scales]
        found = zip(scales, table[seed], strict=True)
        print(f"seed {seed}: " + ", ".join(f"std x {s:g} {n}" for s, n in found))
    total = args.seeds * args.episodes
    print(f"{'std scale':<10} successes of {total} (BC checkpoints of {args.seeds} seeds)")
    for i, scale in enumerate(scales):
        print(f"{scale:<10g} {sum(row[i] for row in table.values())}")
    (args.workdir / "explore_noise.json").write_text(json.dumps({"scales": scales, **table}))


if __name__ == "__main__":
    main()
