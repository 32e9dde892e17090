"""Can a critic on the specialist's inputs rank what a new round's decisions return? A probe
of the value signal the RL actor follows, on a finished ``specialist_curves.py`` run.

For round K of a run: critic ensembles (:class:`fierce_train.rl.learner.CriticEnsemble`, the
learner's architecture) fitted afresh on the replay the learner had after round K (the
demonstrations and rounds 1..K, the run's own reward, the oracle's for an oracle run), then
scored on round K+1's collected decisions, which none of them saw: the Spearman correlation of
Q(z, A_executed) with the decisions' Monte-Carlo return G (``specialist_drift.with_returns``),
beside the correlation of the remaining time b_t alone (what a value that knows only the clock
achieves). Inputs, one ensemble each:

* ``features``: the frozen BC encoder's features z (what the learner's critics read);
* ``features+clock+progress``: z with b_t / T_max and the evaluator's progress at t;
* ``clock+progress+state``: b_t / T_max, the progress and the proprio state, no image features.

Targets: ``td`` (the learner's Bellman target, the round-K actor's mean chunk at t + l with
TD3's smoothing, Polyak 0.005) or ``mc`` (regression onto G: no bootstrapping, the ceiling of
what these inputs can fit). The actor is not updated.

    .venv/bin/python benchmarks/critic_probe.py RUN_DIR [--round 5] [--updates 3000]
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

T_MAX = 500  # the simulator's deadline in control steps (b_t is normalized by it)
INPUTS = ("features", "features+clock+progress", "clock+progress+state")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--round", type=int, default=5, help="K: fit on rounds 0..K")
    parser.add_argument("--updates", type=int, default=3000, help="critic updates per fit")
    parser.add_argument("--record", metavar="NAME", help="also write docs/results/NAME.json")
    parser.add_argument(
        "--report-only",
        action="store_true",
        help="no fits: record the run's critic_probe-roundK.json of an earlier probe",
    )
    args = parser.parse_args()
    saved = args.run / f"critic_probe-round{args.round}.json"
    if args.report_only:
        result = json.loads(saved.read_text())
        if args.record:
            record(args.record, result)
        return
    import numpy as np
    import polars as pl
    import torch
    from scipy.stats import spearmanr

    from benchmarks.specialist_drift import run_table
    from fierce_train.rl.learner import CriticEnsemble, bellman_target, smoothed
    from fierce_train.rl.replay import Replay
    from fierce_train.rl.specialist import Specialist

    torch.set_num_threads(1)
    manifest, _, scale, table = run_table(args.run)
    rounds, k = manifest["rounds"], args.round
    if not 1 <= k < len(rounds) - 1:
        parser.error(f"--round must be 1..{len(rounds) - 2} (round K+1 is held out)")
    specialist = Specialist.load(Path(rounds[k]["specialist"]))
    actor = specialist.learner

    def part(where):
        """Transitions, the extra inputs at t and t + l, and G of the rows ``where`` selects."""
        rows = table.filter(pl.col("bootstrap_valid") & where)
        replay = Replay.from_table(table, scale, specialist.config, where)

        def column(name):
            return torch.from_numpy(rows[name].fill_null(0).to_numpy().astype(np.float32))

        clock = column("remaining_steps") / T_MAX
        next_clock = (clock - column("chunk_length") / T_MAX).clamp_min(0)
        return {
            "t": specialist.transitions(replay),
            "extra": torch.stack([clock, column("progress")], 1),
            "next_extra": torch.stack([next_clock, column("next_progress")], 1),
            "state": torch.from_numpy(replay.states),
            "next_state": torch.from_numpy(replay.next_states),
            "G": column("mc_return"),
            "clock": clock,
        }

    demos = part(pl.col("trajectory_id").is_in(rounds[0]["demo_trajectories"]))
    online = part(pl.col("policy_id").is_in([r["policy_id"] for r in rounds[1 : k + 1]]))
    held = part(pl.col("policy_id") == rounds[k + 1]["policy_id"])

    def inputs(name, p, rows=slice(None), next_=False):
        t = p["t"]
        z = (t.next_features if next_ else t.features)[rows]
        extra = p["next_extra" if next_ else "extra"][rows]
        state = p["next_state" if next_ else "state"][rows]
        if name == "features":
            return z
        if name == "features+clock+progress":
            return torch.cat([z, extra], -1)
        return torch.cat([extra, state], -1)

    def fit(name: str, target_kind: str) -> dict:
        torch.manual_seed(0)
        generator = np.random.default_rng(0)
        width = inputs(name, held, slice(0, 1)).shape[1]
        c = specialist.config
        critics = CriticEnsemble(width + c.chunk_dim, c.hidden, c.critics)
        target = copy.deepcopy(critics).requires_grad_(False)
        optimizer = torch.optim.Adam(critics.parameters(), lr=c.learning_rate)
        started = time.perf_counter()
        for _ in range(args.updates):
            x, a, y = [], [], []
            for p in (demos, online):  # symmetric halves, as the learner draws them
                i = torch.as_tensor(generator.integers(0, len(p["t"]), c.batch // 2))
                t = p["t"]
                x.append(inputs(name, p, i))
                a.append(t.actions[i])
                if target_kind == "mc":
                    y.append(p["G"][i])
                    continue
                with torch.no_grad():
                    chunk = smoothed(actor.mean_chunk(t.next_features[i]))
                    values = target(inputs(name, p, i, next_=True), chunk)
                    y.append(bellman_target(t.rewards[i], t.done[i], t.discount[i], values))
            loss = ((critics(torch.cat(x), torch.cat(a)) - torch.cat(y)) ** 2).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            with torch.no_grad():
                for slow, fast in zip(target.parameters(), critics.parameters(), strict=True):
                    slow.lerp_(fast, c.tau)
        with torch.no_grad():
            q = critics(inputs(name, held), held["t"].actions).mean(0).numpy()
        return {
            "inputs": name,
            "target": target_kind,
            "rho_q_return": float(spearmanr(q, held["G"].numpy()).statistic),
            "seconds": time.perf_counter() - started,
        }

    clock_rho = float(spearmanr(held["clock"].numpy(), held["G"].numpy()).statistic)
    print(f"{args.run.name}, fit on rounds 0-{k}, scored on round {k + 1} ({len(held['t'])} "
          f"decisions): the remaining time alone rho = {clock_rho:.2f}")  # fmt: skip
    found = []
    for name in INPUTS:
        for target_kind in ("td", "mc"):
            row = fit(name, target_kind)
            found.append(row)
            print(f"  {name:<26} {target_kind}: rho(Q, G) = {row['rho_q_return']:.2f} "
                  f"({row['seconds']:.0f} s)", flush=True)  # fmt: skip
    result = {
        "run": args.run.name,
        "round": k,
        "updates": args.updates,
        "held_out": len(held["t"]),
        "clock_rho": clock_rho,
        "fits": found,
    }
    saved.write_text(json.dumps(result, indent=2))
    if args.record:
        record(args.record, result)


def record(name: str, result: dict) -> None:
    """The probe's table as ``docs/results/NAME.json`` (rendered into docs/results.md)."""
    from benchmarks.results_tables import write_result

    k = result["round"]
    write_result(
        name,
        f"Critics fitted on a run's replay, scored on the next round's decisions "
        f"({result['run']}: fitted on rounds 0-{k}, scored on round {k + 1}'s "
        f"{result['held_out']} decisions)",
        f"benchmarks/critic_probe.py RUN_DIR --round {k} --updates {result['updates']} "
        f"--record {name}",
        ["critic inputs", "target", "Spearman rho(Q(z, A), G), held out"],
        [["remaining time alone (no fit)", "-", f"{result['clock_rho']:.2f}"]]
        + [[r["inputs"], r["target"], f"{r['rho_q_return']:.2f}"] for r in result["fits"]],
        f"{result['updates']} critic updates per fit, batches half demonstrations; G the "
        "Monte-Carlo return of the run's reward; td: the learner's Bellman target, mc: "
        "regression onto G.",
    )


if __name__ == "__main__":
    main()
