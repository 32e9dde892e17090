"""``fierce relabel`` (rewards of replay from one frozen evaluator snapshot; the ``[train]``
extra)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .console import Bars, out_console, progress_bars


def relabel_command(
    snapshot: Annotated[Path, typer.Argument(help="Frozen evaluator snapshot.", exists=True)],
    samples: Annotated[
        list[Path],
        typer.Argument(help="Sample directories of the replay (fierce label).", exists=True),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Reward directory to write.")],
    eta: Annotated[float, typer.Option(help="Outcome coefficient (eta).")] = 1.0,
    rho: Annotated[float, typer.Option(help="Time penalty per second (rho).")] = 0.0,
    beta: Annotated[float, typer.Option(help="Risk coefficient (beta).")] = 0.5,
    alpha: Annotated[float, typer.Option(help="Progress-potential coefficient (alpha).")] = 1.0,
    gamma: Annotated[float, typer.Option(help="Discount per command (gamma).")] = 0.99,
) -> None:
    """Relabel every decision transition: eta*d*(2y-1) - rho*l*dt - beta*f + alpha*[(1-d)
    gamma^l p(t+l) - p(t)], each term stored beside the sum; transitions without a defined
    continuation (unknown outcome, intervention, truncation, a missing next decision) are
    flagged and carry no reward."""
    from fierce_train.relabel import RewardConfig, relabel
    from fierce_train.snapshot import load_snapshot

    config = RewardConfig(eta=eta, rho=rho, beta=beta, alpha=alpha, gamma=gamma)
    with progress_bars() as progress:
        report = relabel(load_snapshot(snapshot), samples, out, config, Bars(progress))
    total = sum(report.transitions.values())
    excluded = ", ".join(f"{k} {v}" for k, v in report.excluded.items()) or "none"
    out_console.print(
        f"{out}: {total} transitions ({report.valid} bootstrap-valid; excluded: {excluded}) "
        f"relabelled by snapshot {report.snapshot_id[:16]}"
    )
