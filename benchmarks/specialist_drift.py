"""How far each round's RL chunk sits from the BC chunk, and which of the two the critics
value higher, on the states the specialist itself visited (why an RL run falls or holds).

For a ``specialist_curves.py`` run directory: every round's specialist, on that round's
collected decisions (the last round's reward table holds them all), gives its acting chunk
A_rl (the head's, residual included), the frozen BC reference's chunk A_bc and the critics'
mean Q of both and of the chunk that was executed. Reported per round: the mean absolute
difference |A_rl - A_bc| per command, the share of states where Q(A_bc) > Q(A_rl), the three
mean Q values and the round's evaluation successes.

Whether the critics could steer the actor: each round's critics on the *next* round's
collected decisions, which they never trained on, against what those decisions returned (the
Monte-Carlo return G_t = r_t + (1 - d_t) gamma^l G_{t+l} of the run's own reward, the oracle's
for an oracle run, 0 after a trajectory's last decision): the Spearman correlation of
Q(z, A_executed) with G beside that of the decision's elapsed step (a value that knows only
the clock), and of the critics' advantage Q(z, A) - Q(z, mu(z)) with G - Q(z, mu(z)) (how well
they tell a better chunk from a worse one at the same state: the signal an actor step follows;
0 is none).

    .venv/bin/python benchmarks/specialist_drift.py RUN_DIR [--demo-samples DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

HELD_OUT = ("q_return", "step_return", "advantage_return")


def with_returns(table):
    """``table`` sorted by trajectory and decision, with ``mc_return``
    (:func:`fierce_train.rl.replay.returns_to_go`)."""
    import polars as pl

    from fierce_train.rl.replay import returns_to_go

    table = table.sort("trajectory_id", "anchor_step")
    return table.with_columns(pl.Series("mc_return", returns_to_go(table)))


def run_table(run: Path, demo_samples: Path | None = None):
    """A finished run's manifest, its demonstrations' samples, their command scale and the
    last round's reward table (every decision of the run) with the reward the run learned from
    (the oracle's for an oracle run, as refine computes it) and ``mc_return``."""
    from fierce_train.rl.oracle import run_oracle_rewards
    from fierce_train.rl.replay import command_scale_of, read_rewards

    manifest = json.loads((run / "run.json").read_text())
    rounds = manifest["rounds"]
    table = read_rewards([Path(rounds[-1]["rewards"])])
    demo_samples = demo_samples or Path(manifest["demo_samples"])
    r = manifest["config"]["reward"]
    if r["oracle"]:
        datasets = [Path(entry["dataset"]) for entry in rounds[1:]]
        table = run_oracle_rewards(table, demo_samples, datasets, r["oracle"], r["eta"], r["gamma"])
    return manifest, demo_samples, command_scale_of(demo_samples), with_returns(table)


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
    from scipy.stats import spearmanr

    from fierce_train.rl.replay import Replay
    from fierce_train.rl.specialist import Specialist

    torch.set_num_threads(1)
    manifest, _, scale, table = run_table(args.run, args.demo_samples)
    rounds = manifest["rounds"]
    print(
        f"{'round':<6} {'|A_rl - A_bc|':<14} {'Q prefers BC':<13} {'Q(A_rl)':<8} "
        f"{'Q(A_bc)':<8} {'Q(executed)':<12} {'evaluation':<11} held out: rho(Q, G) "
        "rho(step, G) rho(A, G - V)"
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
        ahead = {}
        if entry["round"] < len(rounds) - 1:  # the next round's decisions: held out
            held = pl.col("policy_id") == rounds[entry["round"] + 1]["policy_id"]
            unseen = Replay.from_table(table, scale, specialist.config, held)
            returns = table.filter(pl.col("bootstrap_valid") & held)
            with torch.no_grad():
                z = specialist.features(unseen.frames, unseen.states)
                q = learner.critics(z, torch.from_numpy(unseen.actions)).mean(0).numpy()
                v = learner.critics(z, learner.mean_chunk(z)).mean(0).numpy()
            g = returns["mc_return"].to_numpy()
            ahead = {
                "q_return": float(spearmanr(q, g).statistic),
                "step_return": float(spearmanr(returns["anchor_step"].to_numpy(), g).statistic),
                "advantage_return": float(spearmanr(q - v, g - v).statistic),
            }
        row = {
            "round": entry["round"],
            "distance": float((rl - bc).abs().mean()),
            "prefers_bc": float((q_bc > q_rl).float().mean()),
            "q_rl": float(q_rl.mean()),
            "q_bc": float(q_bc.mean()),
            "q_executed": float(q_data.mean()),
            "evaluation_successes": entry["evaluation"]["successes"],
            **ahead,
        }
        found.append(row)
        print(
            f"{row['round']:<6} {row['distance']:<14.3f} {row['prefers_bc']:<13.2f} "
            f"{row['q_rl']:<8.2f} {row['q_bc']:<8.2f} {row['q_executed']:<12.2f} "
            f"{row['evaluation_successes']}/{entry['evaluation']['rollouts']:<8} "
            + "  ".join(f"{row[k]:.2f}" for k in HELD_OUT if k in row)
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
                "next round: rho(Q, G)",
                "rho(elapsed step, G)",
                "rho(Q - V, G - V)",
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
                    *(f"{r[k]:.2f}" if k in r else "-" for k in HELD_OUT),
                ]
                for r in found
            ],
            "On the states each round's rollouts visited; Q the critics' mean; native command "
            "units, [-1, 1] per command. The last three columns: the round's critics on the "
            "next round's collected decisions (never trained on), Spearman correlations with "
            "the decisions' Monte-Carlo return G of the run's reward; V = Q(z, mu(z)).",
        )


if __name__ == "__main__":
    main()
