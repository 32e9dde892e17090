"""What every command shares: the consoles, exit codes, progress bars and option parsing.

Exit codes: 0 done; 1 a check found problems (split leaks, severe findings, corrupt files) or
the run failed (the disk: full, read-only, missing); 2 bad usage, an invalid config or an
input that is not what the command reads (a directory whose files fail verification, a path in
a data file that leads outside its folder); 3 finished, but some inputs or episodes were
quarantined (see ``quarantine.parquet``). Every error is one line on stderr, ``error: ...``.
``fierce`` (or a command group) with no command prints its help and exits 0.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from typing import Annotated, Literal

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from fierce_data.errors import FierceError

try:  # typer 0.2x carries its own copy of click; its exceptions are those it raises
    from typer._click import exceptions as click_errors
except ImportError:  # pragma: no cover - older typer on the real click
    from click import exceptions as click_errors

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
    "cache": "decoding frames",
    "match": "matching videos to parents",
    "verify": "verifying files",
    "relabel": "relabelling splits",
    "rounds": "refinement rounds",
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


class _LazyProgress(Progress):
    """rich's Progress, drawn from its first bar on: a command that fails before any work
    (or that has none) leaves stderr to its error line, with no blank line that an empty
    display would print when it stops."""

    def start(self) -> None:  # at the first add_task
        pass

    def add_task(self, *args, **kwargs):
        if not self.disable and not self.live.is_started:
            self.live.start(refresh=True)
        return super().add_task(*args, **kwargs)

    def stop(self) -> None:
        if self.live.is_started:
            super().stop()


def progress_bars(enabled: bool = True) -> Progress:
    """Progress bars on stderr, from the first one on (none drawn when not ``enabled``: a
    torchrun rank but the first)."""
    return _LazyProgress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=err_console,
        transient=False,
        disable=not enabled,
    )


def plural(count: int, noun: str) -> str:
    """``1 split``, ``2 splits``: a count and its noun (a regular plural)."""
    return f"{count} {noun}" if count == 1 else f"{count} {noun}s"


def parse_pairs(values: list[str], option: str) -> dict[str, str]:
    """KEY=VALUE options into a dict; a malformed one is a usage error naming it."""
    parsed = {}
    for value in values:
        key, sep, rest = value.partition("=")
        if not sep or not key or not rest:
            fail(f"{option} {value!r}: expected KEY=VALUE", EXIT_USAGE)
        parsed[key] = rest
    return parsed


def fail(message: object, code: int) -> None:
    """Print ``error: message`` as one line and exit with ``code``."""
    err_console.print(f"[red]error:[/red] {escape(str(message))}", soft_wrap=True)
    raise typer.Exit(code)


def moved(command: Callable, now: str) -> Callable:
    """``command`` under the spelling it had before it moved to ``fierce NOW``: it runs as
    before, after one line on stderr saying where it went."""

    @functools.wraps(command)
    def run(*args, **kwargs):
        err_console.print(
            f"note: this command is now `fierce {now}`; the old spelling goes in the next release",
            soft_wrap=True,
        )
        return command(*args, **kwargs)

    return run


def reported(command: Callable) -> Callable:
    """``command`` with what fierce raises about its inputs (exit 2) and what the disk
    raises (exit 1) printed as one line instead of a traceback."""

    @functools.wraps(command)
    def run(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except FierceError as err:
            fail(err, EXIT_USAGE)
        except OSError as err:
            named = err.filename is not None and err.strerror
            fail(f"{err.filename}: {err.strerror}" if named else err, EXIT_PROBLEMS)

    return run


class OneLineErrors(typer.core.TyperGroup):
    """The root command: a usage error (a bad option value, a missing argument) is one line
    naming the command's help, like every other error; ``fierce`` or a command group given
    no command prints its help on stdout and exits 0."""

    def main(self, *args, standalone_mode: bool = True, **kwargs):
        if not standalone_mode:
            return super().main(*args, standalone_mode=False, **kwargs)
        try:
            code = super().main(*args, standalone_mode=False, **kwargs)
        except click_errors.NoArgsIsHelpError as err:  # bare `fierce` or group: its help
            if err.format_message():  # rich help is printed as it is made, plain is returned
                typer.echo(err.format_message())
            sys.exit(EXIT_OK)
        except click_errors.ClickException as err:
            hint = f" (see {err.ctx.command_path} --help)" if getattr(err, "ctx", None) else ""
            err_console.print(
                f"[red]error:[/red] {escape(err.format_message())}{hint}", soft_wrap=True
            )
            sys.exit(err.exit_code)
        except typer.Abort:
            err_console.print("[red]error:[/red] aborted", soft_wrap=True)
            sys.exit(EXIT_PROBLEMS)
        sys.exit(code if isinstance(code, int) else EXIT_OK)


# the options of every command that runs a stage on an engine (with its own --workers)
EngineKind = Annotated[
    Literal["local", "ray"],
    typer.Option(help="local: this machine's processes (--workers); ray: Ray tasks."),
]
RayAddress = Annotated[
    str | None,
    typer.Option(
        help="With --engine ray: HOST:PORT (or auto) of a running cluster to join, whose "
        "nodes see the run's files at the same paths (default: a Ray instance of its own "
        "on this machine, with --workers CPUs)."
    ),
]


def make_engine(kind: str, workers: int, ray_address: str | None):
    """The engine of ``--engine``: for local, a pool of --workers processes (None for one:
    the stage runs in this process); for ray, a Ray engine that prints one line on stderr
    when it connects, saying what it runs on (``ray: a local instance of 2 CPUs``, ``ray:
    the cluster at HOST:PORT, 4 CPUs on 2 nodes``)."""
    import importlib.util

    if kind == "local":
        if ray_address:
            fail("--ray-address needs --engine ray", EXIT_USAGE)
        from fierce_data.engine import LocalEngine

        return LocalEngine(workers) if workers > 1 else None
    if importlib.util.find_spec("ray") is None:
        fail("--engine ray needs the [ray] extra: uv sync --extra ray", EXIT_USAGE)
    from fierce_data.engine.ray import RayEngine

    def connected(what: str) -> None:
        err_console.print(f"ray: {escape(what)}", soft_wrap=True, highlight=False)

    return RayEngine(ray_address, num_cpus=None if ray_address else workers, on_connect=connected)
