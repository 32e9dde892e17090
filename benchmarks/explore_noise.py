"""How the exploration noise of collection changes what the BC specialist achieves.

From a ``specialist_curves.py`` work directory: each seed's BC checkpoint (round 0 of its
``--condition`` run), rolled out on that seed's evaluation tasks (the grid's,
``EVAL_SEED + seed``) with Gaussian noise of std s on every command of the mean chunk (what
the refinement rounds collect with, ``--collect-noise``); s = 0 is the mean chunk the
evaluation uses.

    .venv/bin/python benchmarks/explore_noise.py --workdir DIR [--scales 0,0.1,0.3]
        [--episodes 20] [--seeds 0,1,2] [--condition oracle-dense]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workdir", type=Path, required=True)
    parser.add_argument("--scales", default="0,0.1,0.3")
    parser.add_argument("--condition", default="oracle-dense")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seeds", default="0,1,2")
    args = parser.parse_args()
    import torch

    from fierce_train.rl.refine import EVAL_SEED, _rollouts
    from fierce_train.rl.specialist import Specialist

    torch.set_num_threads(1)
    scales = [float(s) for s in args.scales.split(",")]
    table = {}
    seeds = [int(s) for s in args.seeds.split(",")]
    for seed in seeds:
        run_dir = args.workdir / "runs" / f"{args.condition}-seed{seed}"
        run = json.loads((run_dir / "run.json").read_text())
        specialist = Specialist.load(Path(run["rounds"][0]["specialist"]))
        table[seed] = [  # refine's evaluation rollouts, with the noise collection uses
            _rollouts(specialist, args.episodes, EVAL_SEED + seed, 64, "probe", 0, None, s)[
                "successes"
            ]
            for s in scales
        ]
        found = zip(scales, table[seed], strict=True)
        print(f"seed {seed}: " + ", ".join(f"std {s:g}: {n}" for s, n in found))
    total = len(seeds) * args.episodes
    print(f"{'std':<10} successes of {total} (BC checkpoints of {len(seeds)} seeds)")
    for i, scale in enumerate(scales):
        print(f"{scale:<10g} {sum(row[i] for row in table.values())}")
    (args.workdir / "explore_noise.json").write_text(json.dumps({"scales": scales, **table}))


if __name__ == "__main__":
    main()
