"""``fierce rl relabel`` (rewards of replay from one frozen evaluator snapshot) and ``fierce rl
refine`` (refinement rounds of the specialist on the bundled simulator); the ``[train]``,
``[lerobot]`` and, for refine, ``[sim]`` extras."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import typer

from fierce_train.rl.config import RefineConfig, RewardConfig, SpecialistConfig

from .console import Bars, out_console, progress_bars

rl_app = typer.Typer(
    help="The specialist: rewards relabelled from a frozen snapshot, and refinement rounds.",
    no_args_is_help=True,
)

Eta = Annotated[float, typer.Option(help="Outcome coefficient (eta).")]
Rho = Annotated[float, typer.Option(help="Time penalty per second (rho).")]
Beta = Annotated[float, typer.Option(help="Risk coefficient (beta; 0: no risk penalty).")]
Alpha = Annotated[float, typer.Option(help="Progress-potential coefficient (alpha).")]
Gamma = Annotated[float, typer.Option(help="Discount per command (gamma).")]


@rl_app.command("relabel")
def relabel_command(
    snapshot: Annotated[Path, typer.Argument(help="Frozen evaluator snapshot.", exists=True)],
    samples: Annotated[
        list[Path],
        typer.Argument(help="Sample directories of the replay (fierce label).", exists=True),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Reward directory to write.")],
    eta: Eta = RewardConfig.eta,
    rho: Rho = RewardConfig.rho,
    beta: Beta = RewardConfig.beta,
    alpha: Alpha = RewardConfig.alpha,
    gamma: Gamma = RewardConfig.gamma,
) -> None:
    """Relabel every decision transition: eta*d*(2y-1) - rho*l*dt - beta*f + alpha*[(1-d)
    gamma^l p(t+l) - p(t)], each term stored beside the sum; transitions without a defined
    continuation (unknown outcome, intervention, truncation, a missing next decision) are
    flagged and carry no reward."""
    from fierce_train.evaluator.snapshot import load_snapshot
    from fierce_train.rl.relabel import relabel

    config = RewardConfig(eta=eta, rho=rho, beta=beta, alpha=alpha, gamma=gamma)
    with progress_bars() as progress:
        report = relabel(load_snapshot(snapshot), samples, out, config, Bars(progress))
    total = sum(report.transitions.values())
    excluded = ", ".join(f"{k} {v}" for k, v in report.excluded.items()) or "none"
    out_console.print(
        f"{out}: {total} transitions ({report.valid} bootstrap-valid; excluded: {excluded}) "
        f"relabelled by snapshot {report.snapshot_id[:16]}"
    )


@rl_app.command("refine")
def refine_command(
    run: Annotated[Path, typer.Argument(help="Run directory (resumed if it holds run.json).")],
    demos: Annotated[
        Path, typer.Option(help="Sample directory of the demonstrations (fierce label).")
    ],
    snapshot: Annotated[Path, typer.Option(help="Initial evaluator snapshot.", exists=True)],
    rounds: Annotated[int, typer.Option(min=1, help="Refinement rounds.")] = RefineConfig.rounds,
    rollouts: Annotated[
        int, typer.Option(min=1, help="Rollouts collected per round.")
    ] = RefineConfig.rollouts_per_round,
    demo_count: Annotated[
        int, typer.Option("--demo-count", min=1, help="Successful demonstrations for BC.")
    ] = RefineConfig.demos,
    updates_per_decision: Annotated[
        float, typer.Option(min=0, help="Learner steps per decision collected.")
    ] = RefineConfig.updates_per_decision,
    eval_episodes: Annotated[
        int, typer.Option(min=0, help="Evaluation rollouts after every round (0: none).")
    ] = RefineConfig.eval_episodes,
    frozen_evaluator: Annotated[
        bool, typer.Option(help="Keep the initial snapshot for every round (no refresh).")
    ] = not RefineConfig.refresh_evaluator,
    collect_noise: Annotated[
        float,
        typer.Option(
            min=0, help="Std of the Gaussian noise on every collected command (native units)."
        ),
    ] = RefineConfig.collect_noise,
    bc_steps: Annotated[
        int, typer.Option(min=0, help="BC steps of the initialization (see bc_probe.py).")
    ] = SpecialistConfig.bc_steps,
    bc_cache: Annotated[
        Path | None,
        typer.Option(
            help="Directory of BC fits shared by runs: a fit of the same demonstrations and "
            "actor config is loaded, not fitted again (e.g. across reward conditions)."
        ),
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the run.")] = RefineConfig.seed,
    oracle: Annotated[
        float,
        typer.Option(
            min=0,
            help="> 0: the simulator's own shaped reward times this, plus the outcome, in "
            "place of the evaluator's terms (a benchmark condition; logs recorded with "
            "sim_reward).",
        ),
    ] = RewardConfig.oracle,
    learner: Annotated[
        Literal["rl", "filtered-bc"],
        typer.Option(
            help="rl: TD3+BC-style RL on the relabelled replay; filtered-bc: BC continued "
            "every round on the demonstrations and the successes collected so far."
        ),
    ] = RefineConfig.learner,
    refit_steps: Annotated[
        int, typer.Option(min=1, help="filtered-bc: BC steps of each round's refit.")
    ] = RefineConfig.refit_steps,
    actor: Annotated[
        Literal["td3bc", "awac"],
        typer.Option(
            help="rl: the actor's objective, the critics' gradient plus a BC term (td3bc) or "
            "regression onto the replay's chunks weighted by their advantage (awac)."
        ),
    ] = SpecialistConfig.actor,
    mc_bound: Annotated[
        bool,
        typer.Option(
            help="rl: the critics' target never below the decision's own Monte-Carlo return (MCAC)."
        ),
    ] = SpecialistConfig.mc_bound,
    device: Annotated[
        str,
        typer.Option(help="Where the specialist learns and acts: cpu, cuda, cuda:N or auto."),
    ] = "cpu",
    eta: Eta = RewardConfig.eta,
    rho: Rho = RewardConfig.rho,
    beta: Beta = RewardConfig.beta,
    alpha: Alpha = RewardConfig.alpha,
    gamma: Gamma = RewardConfig.gamma,
) -> None:
    """BC from the successful demonstrations, then rounds of: collect rollouts, restore and
    label them, refresh + calibrate the evaluator into a frozen snapshot, relabel the whole
    replay, update the specialist (critic warm-up, then TD3+BC on frozen features). Every
    artifact is named in run.json."""
    from fierce_train.rl.refine import refine

    config = RefineConfig(
        rounds=rounds,
        rollouts_per_round=rollouts,
        demos=demo_count,
        updates_per_decision=updates_per_decision,
        refresh_evaluator=not frozen_evaluator,
        eval_episodes=eval_episodes,
        collect_noise=collect_noise,
        seed=seed,
        learner=learner,
        refit_steps=refit_steps,
        reward=RewardConfig(eta=eta, rho=rho, beta=beta, alpha=alpha, gamma=gamma, oracle=oracle),
        specialist=SpecialistConfig(bc_steps=bc_steps, actor=actor, mc_bound=mc_bound),
    )
    with progress_bars() as progress:
        manifest = refine(run, demos, snapshot, config, Bars(progress), bc_cache, device)
    for entry in manifest["rounds"]:
        evaluation = entry.get("evaluation")
        shown = f", evaluation success {evaluation['success_fraction']:.2f}" if evaluation else ""
        collected = (
            f"{entry['successes']}/{entry['rollouts']} collected rollouts succeeded"
            if entry["round"]
            else "BC initialization"
        )
        out_console.print(
            f"round {entry['round']}: {collected}{shown}; snapshot {entry['snapshot_id'][:16]}"
        )
    out_console.print(f"run manifest: {run / 'run.json'}")
