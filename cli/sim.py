"""``fierce sim generate``: simulator corpora recorded as robot logs (the ``[sim]`` extra)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .console import EXIT_USAGE, Bars, fail, out_console, progress_bars

sim_app = typer.Typer(help="Simulator corpora (needs the \\[sim] extra).", no_args_is_help=True)


@sim_app.command("generate")
def sim_generate(
    out: Annotated[
        Path,
        typer.Option(
            "--out",
            "-o",
            help="Corpus directory (new, or an unfinished one of the same options to resume).",
        ),
    ],
    rollouts: Annotated[int, typer.Option(min=1, help="Number of rollouts.")] = 30,
    seed: Annotated[int, typer.Option(help="Seed of everything random in the corpus.")] = 0,
    image_size: Annotated[int, typer.Option(min=16, help="Camera side in pixels.")] = 128,
    grip_strength: Annotated[
        tuple[float, float] | None,
        typer.Option(help="Range of the gripper's strength s, drawn per rollout [0.3 1.0]."),
    ] = None,
    grip_fade: Annotated[
        tuple[float, float] | None,
        typer.Option(help="Range of the gripper's fade r, drawn per rollout [0.0 0.006]."),
    ] = None,
    branch_rollouts: Annotated[
        int | None,
        typer.Option(min=0, help="Branch from the first N rollouts (default: 0-4 and 6)."),
    ] = None,
    branch_states: Annotated[int, typer.Option(min=0, help="Branch states per rollout.")] = 2,
    candidates: Annotated[int, typer.Option(min=2, help="Candidate chunks per state (K).")] = 4,
    repeats: Annotated[int, typer.Option(min=1, help="Continuations per candidate (M).")] = 8,
    workers: Annotated[
        int, typer.Option(min=1, help="Processes recording rollouts (same bytes for any).")
    ] = 1,
) -> None:
    """Record MetaWorld peg-insert-side rollouts as ROS2 MCAP logs, with outcome sidecars and
    same-state branches (needs the \\[sim] extra and an off-screen OpenGL such as OSMesa).
    A run that stopped part way resumes with the same command and --out."""
    try:
        from fierce_data.sim.peg_insert_corpus import cli_spec, generate_corpus
    except RuntimeError as err:
        fail(f"{err}", EXIT_USAGE)
    grip = {"grip_strength": grip_strength, "grip_fade": grip_fade}
    spec = cli_spec(
        branch_rollouts,
        rollouts=rollouts,
        seed=seed,
        image_size=image_size,
        branch_states=branch_states,
        candidates=candidates,
        repeats=repeats,
        **{k: tuple(v) for k, v in grip.items() if v is not None},
    )
    with progress_bars() as progress:
        try:
            summary = generate_corpus(out, spec, progress=Bars(progress), workers=workers)
        except (RuntimeError, FileExistsError) as err:
            fail(f"{err}", EXIT_USAGE)
    out_console.print(
        f"{out}: outcomes {summary['outcomes']} (failures {summary['failure_modes']}), "
        f"{summary['branch_sets']} branch sets ({summary['branch_rows']} candidate rows)"
    )
