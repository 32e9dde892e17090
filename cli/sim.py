"""``fierce sim generate``: simulator corpora recorded as robot logs (the ``[sim]`` extra)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .console import EXIT_USAGE, Bars, fail, out_console, progress_bars

sim_app = typer.Typer(help="Simulator corpora (needs the \\[sim] extra).", no_args_is_help=True)


@sim_app.command("generate")
def sim_generate(
    out: Annotated[Path, typer.Option("--out", "-o", help="Corpus directory (must not exist).")],
    rollouts: Annotated[int, typer.Option(min=1, help="Number of rollouts.")] = 30,
    seed: Annotated[int, typer.Option(help="Seed of everything random in the corpus.")] = 0,
) -> None:
    """Record MetaWorld peg-insert-side rollouts as ROS2 MCAP logs, with outcome sidecars and
    same-state branches (needs the \\[sim] extra and an off-screen OpenGL such as OSMesa)."""
    try:
        from fierce_data.sim.peg_insert import CorpusSpec, generate_corpus
    except RuntimeError as err:
        fail(f"{err}", EXIT_USAGE)
    if out.exists():
        fail(f"{out} exists; choose a new directory", EXIT_USAGE)
    with progress_bars() as progress:
        try:
            summary = generate_corpus(
                out, CorpusSpec(seed=seed, rollouts=rollouts), progress=Bars(progress)
            )
        except RuntimeError as err:
            fail(f"{err}", EXIT_USAGE)
    out_console.print(
        f"{out}: outcomes {summary['outcomes']}, {summary['branch_sets']} branch "
        f"sets ({summary['branch_rows']} candidate rows)"
    )
