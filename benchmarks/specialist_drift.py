"""How far each round's RL chunk sits from the BC chunk, and which of the two the critics
value higher, on the states the specialist itself visited (why an RL run falls or holds).

For a ``specialist_curves.py`` run directory: every round's specialist, on that round's
collected decisions (the last round's reward table holds them all), gives its acting chunk
A_rl (the head's, residual included), the frozen BC reference's chunk A_bc and the critics'
mean Q of both and of the chunk that was executed. Reported per round: the mean absolute
difference |A_rl - A_bc| per command, the share of states where Q(A_bc) > Q(A_rl), the three
mean Q values and the round's evaluation successes.

    .venv/bin/python benchmarks/specialist_drift.py RUN_DIR [--demo-samples DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--demo-samples", type=Path, help="default: the run's")
    parser.add_argument(
        "--record", metavar="NAME", help="also write the table as docs/results/NAME.json"
    )
    args = parser.parse_args()
    import polars as pl
    import torch

    from fierce_train.rl.replay import Replay, command_scale_of, read_rewards
    from fierce_train.rl.specialist import Specialist

    torch.set_num_threads(1)
    manifest = json.loads((args.run / "run.json").read_text())
    rounds = manifest["rounds"]
    table = read_rewards([Path(rounds[-1]["rewards"])])
    scale = command_scale_of(args.demo_samples or Path(manifest["demo_samples"]))
    print(
        f"{'round':<6} {'|A_rl - A_bc|':<14} {'Q prefers BC':<13} {'Q(A_rl)':<8} "
        f"{'Q(A_bc)':<8} {'Q(executed)':<12} evaluation"
    )
    found = []
    for entry in rounds[1:]:
        specialist = Specialist.load(Path(entry["specialist"]))
        rows = pl.col("policy_id") == entry["policy_id"]
        visited = Replay.from_table(table, scale, specialist.config, rows)
        learner = specialist.learner
        with torch.no_grad():
            z = specialist.features(visited.frames, visited.states)
            rl = learner.mean_chunk(z)
            bc = torch.tanh(learner.reference(z))
            q_rl, q_bc = learner.critics(z, rl).mean(0), learner.critics(z, bc).mean(0)
            q_data = learner.critics(z, torch.from_numpy(visited.actions)).mean(0)
        row = {
            "round": entry["round"],
            "distance": float((rl - bc).abs().mean()),
            "prefers_bc": float((q_bc > q_rl).float().mean()),
            "q_rl": float(q_rl.mean()),
            "q_bc": float(q_bc.mean()),
            "q_executed": float(q_data.mean()),
            "evaluation_successes": entry["evaluation"]["successes"],
        }
        found.append(row)
        print(
            f"{row['round']:<6} {row['distance']:<14.3f} {row['prefers_bc']:<13.2f} "
            f"{row['q_rl']:<8.2f} {row['q_bc']:<8.2f} {row['q_executed']:<12.2f} "
            f"{row['evaluation_successes']}/{entry['evaluation']['rollouts']}"
        )
    (args.run / "drift.json").write_text(json.dumps(found, indent=2))
    if args.record:
        sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
        from benchmarks.results_tables import write_result

        config = manifest["config"]["specialist"]
        learner = "IBRL reference" if config.get("reference") else "no reference"
        if config.get("residual"):
            learner += f", residual {config['residual']:g}"
        write_result(
            args.record,
            f"The RL chunk against the BC chunk, per round ({args.run.name}: {learner})",
            f"benchmarks/specialist_drift.py RUN_DIR --record {args.record}",
            [
                "round",
                "mean abs(A_rl - A_bc)",
                "Q prefers A_bc",
                "Q(A_rl)",
                "Q(A_bc)",
                "Q(executed)",
                "evaluation successes",
            ],
            [
                [
                    r["round"],
                    f"{r['distance']:.3f}",
                    f"{r['prefers_bc']:.2f}",
                    f"{r['q_rl']:.2f}",
                    f"{r['q_bc']:.2f}",
                    f"{r['q_executed']:.2f}",
                    r["evaluation_successes"],
                ]
                for r in found
            ],
            "On the states each round's rollouts visited; Q the critics' mean; native command "
            "units, [-1, 1] per command.",
        )


if __name__ == "__main__":
    main()
