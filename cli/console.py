"""What every command shares: the consoles, exit codes, progress bars and option parsing.

Exit codes: 0 done; 1 a check found problems (split leaks, severe findings) or the run
failed; 2 bad usage or an invalid config; 3 finished, but some inputs or episodes were
quarantined (see ``quarantine.parquet``).
"""

from __future__ import annotations

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

EXIT_OK, EXIT_PROBLEMS, EXIT_USAGE, EXIT_QUARANTINED = 0, 1, 2, 3
out_console = Console()
err_console = Console(stderr=True)


PHASES = {
    "restore": "restoring logs",
    "write": "writing shards",
    "rollouts": "recording rollouts",
    "branches": "running branches",
    "audit": "auditing episodes",
    "export": "exporting episodes",
    "label": "labelling trajectories",
    "train": "training",
    "match": "matching videos to parents",
    "verify": "verifying files",
}


class Bars:
    """One rich progress bar per phase ('restore', 'write')."""

    def __init__(self, progress: Progress):
        self.progress, self.tasks = progress, {}

    def __call__(self, phase: str, done: int, total: int) -> None:
        if phase not in self.tasks:
            label = PHASES.get(phase, phase)
            self.tasks[phase] = self.progress.add_task(label, total=total)
        self.progress.update(self.tasks[phase], completed=done, total=total)


def progress_bars() -> Progress:
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=err_console,
        transient=False,
    )


def parse_pairs(values: list[str], option: str) -> dict[str, str]:
    """KEY=VALUE options into a dict; a malformed one is a usage error naming it."""
    parsed = {}
    for value in values:
        key, sep, rest = value.partition("=")
        if not sep or not key or not rest:
            err_console.print(f"[red]error:[/red] {option} {value!r}: expected KEY=VALUE")
            raise typer.Exit(EXIT_USAGE)
        parsed[key] = rest
    return parsed
