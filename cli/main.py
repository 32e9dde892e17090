"""The ``fierce`` command line: this module only assembles the app from the command groups.

Each group is one module (``cli/restore.py``, ``cli/label.py``, ...): thin, it parses, calls
the library and prints; what they share (consoles, exit codes, progress bars) is in
``cli/console.py``, exit codes documented there.
"""

from __future__ import annotations

from typing import Annotated

import typer

from fierce_data import __version__

from . import audit, config, demo, export, inspect, label, report, restore, rl, sim, train, view
from .console import OneLineErrors, moved, out_console, reported

app = typer.Typer(
    cls=OneLineErrors,
    help="Restore robot logs into honest, parent-split training data.",
    no_args_is_help=True,
    add_completion=False,
    context_settings={"help_option_names": ["-h", "--help"]},
    rich_markup_mode="markdown",
)
app.add_typer(config.config_app, name="config")
app.add_typer(restore.manifest_app, name="manifest")
app.add_typer(restore.split_app, name="split")
app.add_typer(export.export_app, name="export")
app.add_typer(sim.sim_app, name="sim")
app.add_typer(train.train_app, name="train")
app.add_typer(rl.rl_app, name="rl")
app.command("inspect")(inspect.inspect_command)
app.command("restore")(restore.restore_command)
app.command("verify")(restore.verify_command)
app.command("demo")(demo.demo_command)
app.command("audit")(audit.audit_command)
app.command("label")(label.label_command)
app.command("masks")(label.masks_command)
app.command("evaluate")(train.evaluate_command)
app.command("view")(view.view_command)
app.command("report")(report.report_command)
# the spellings of the previous release, for one more: hidden, each says where it went
app.command("calibrate", hidden=True)(moved(train.calibrate_command, "train calibrate"))
app.command("relabel", hidden=True)(moved(rl.relabel_command, "rl relabel"))
GROUPS = (
    app,
    config.config_app,
    restore.manifest_app,
    restore.split_app,
    export.export_app,
    sim.sim_app,
    train.train_app,
    rl.rl_app,
)
for command in (command for group in GROUPS for command in group.registered_commands):
    command.callback = reported(command.callback)  # every error one line (cli/console.py)


def _version(value: bool) -> None:
    if value:
        out_console.print(f"fierce {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version.")
    ] = False,
):
    """fierce: restore, split and shard robot logs for progress-failure evaluators."""


if __name__ == "__main__":
    app()
