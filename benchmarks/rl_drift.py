"""How far the specialist's first learner steps move the BC actor away from the demonstrations
(why the learning curves fell after BC).

From a ``specialist_curves.py`` work directory: one run's BC checkpoint (round 0) and its round
1 replay (the demonstrations and the round's rollouts, relabelled). For each learner variant
the BC checkpoint is loaded into it (the same weights, critics included) and ``--steps``
learner steps of :meth:`Specialist.update` run on symmetric batches of that replay; reported
is the actor's mean-chunk error on every 4th demonstration transition (squared, native units:
the BC loss's regression term) after each quarter of the steps, beside BC's own (step 0) and a
constant chunk (the demonstrations' mean), the trivial baseline a ruined actor falls to.

Variants (``VARIANTS``): lerobot's shared encoder (the critic trains the encoder the actor
reads) and two encoders, each with BC weights in the actor loss; "critic only" switches the
actor's and the temperature's optimizers off (learning rate 0), so what moves is what the
critic's updates alone do to the actor.

    .venv/bin/python benchmarks/rl_drift.py --workdir DIR [--run sparse-seed0] [--steps 60]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

VARIANTS = {  # name: (shared encoder, BC weight, actor updated)
    "shared encoder, weight 1": (True, 1.0, True),
    "shared encoder, critic only": (True, 1.0, False),
    "shared encoder, weight 10": (True, 10.0, True),
    "two encoders, weight 1": (False, 1.0, True),
    "two encoders, weight 3": (False, 3.0, True),
    "two encoders, weight 10 (the default)": (False, 10.0, True),
    "two encoders, critic only": (False, 10.0, False),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workdir", type=Path, required=True)
    parser.add_argument("--run", default="sparse-seed0", help="a run with round 1 finished")
    parser.add_argument("--steps", type=int, default=60)
    args = parser.parse_args()

    import numpy as np
    import polars as pl
    import torch

    from fierce_train.rl.replay import Replay, command_scale_of, read_rewards, symmetric_batches
    from fierce_train.rl.specialist import Specialist, _distribution

    torch.set_num_threads(1)
    run = json.loads((args.workdir / "runs" / args.run / "run.json").read_text())
    bc, first = run["rounds"][0], run["rounds"][1]
    scale = command_scale_of(Path(run["demo_samples"]))
    table = read_rewards([Path(first["rewards"])])
    config = Specialist.load(Path(bc["specialist"])).config
    demos = Replay.from_table(
        table, scale, config, pl.col("trajectory_id").is_in(bc["demo_trajectories"])
    )
    online = Replay.from_table(table, scale, config, pl.col("policy_id") == first["policy_id"])
    probe = demos.batch(np.arange(0, len(demos), 4))
    constant = float(((probe["action"] - torch.as_tensor(demos.actions).mean(0)) ** 2).mean())

    def error(specialist: Specialist) -> float:
        specialist.policy.eval()
        with torch.no_grad():
            mean, _ = _distribution(specialist.policy.actor, probe["state"])
        return float(((torch.tanh(mean) - probe["action"]) ** 2).mean())

    print(
        f"{args.run}: BC checkpoint and round 1's replay ({len(demos)} demonstration and "
        f"{len(online)} online transitions); {args.steps} learner steps; mean-chunk squared "
        f"error on {len(probe['action'])} demonstration transitions; constant chunk "
        f"{constant:.3f}"
    )
    print(f"{'variant':<40} {'BC':>6}  after each quarter of the steps   seconds")
    results = {"constant": constant, "variants": {}}
    for name, (shared, weight, actor_updated) in VARIANTS.items():
        specialist = Specialist.load(
            Path(bc["specialist"]), shared_encoder=shared, bc_weight=weight
        )
        if not actor_updated:
            for optimizer in ("actor", "temperature"):
                for group in specialist.sac.optimizers[optimizer].param_groups:
                    group["lr"] = 0.0
        start = error(specialist)
        generator = np.random.default_rng(0)
        batches = symmetric_batches(demos, online, config.batch, generator, specialist.augment)
        quarters, started = [], time.perf_counter()
        for step in range(1, args.steps + 1):
            specialist.update(batches)
            if step % max(1, args.steps // 4) == 0:
                quarters.append(error(specialist))
        seconds = time.perf_counter() - started
        results["variants"][name] = {"bc": start, "quarters": quarters, "seconds": seconds}
        shown = "  ".join(f"{q:.3f}" for q in quarters)
        print(f"{name:<40} {start:>6.3f}  {shown:<32} {seconds:>7.0f}")
    (args.workdir / "rl_drift.json").write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
