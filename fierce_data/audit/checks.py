"""The audit: a source's declared conventions against what its restored data shows.

Every check reads one episode (its row and steps) and emits findings ``(source, parent_id,
field, check, severity, value, evidence)``. Severities: ``severe`` means the declaration and
the data disagree in a way that corrupts labels (later stages mask the losses the field
feeds); ``warning`` means something to look at; ``info`` records what a check could not test.
Nothing is fixed here: the data stays as restored, the findings travel beside it.

Checks (``CHECKS``): finite values; gripper range and binarity; gripper command against the
measured gripper (an inverted convention); a gripper or arm "command" that equals the
measured state; angle magnitudes against radians / degrees; position scale against metres /
millimetres; the state's units (magnitudes, and its scale against an absolute command);
absolute against delta commands; commands that are really measured displacement (command =
state[t+1] - state[t]); the state's lag behind its command at the streams' own stamps (a state
that moves first: a command clock running late); header clocks skewed against the recorder's;
timestamp jitter and gaps per stream; blank camera views (one image all episode long) and
frozen streams (over the time range of the repeated frames); raw quaternion norms; the share
of invalid steps; and, from the quarantine, non-monotonic timestamps.

A passive recording (no command logged, ``command_convention`` null) has nothing the command
checks (``COMMAND_CHECKS``) could test: they are skipped for it, and one ``info`` finding
(``no_command``) says so; the state, camera and timing checks run as for any episode.

Here: the registry of checks (:data:`CHECKS`, :data:`COMMAND_CHECKS`), the checks of one
episode (:func:`episode_findings`) and of a dataset (:func:`audit_dataset`, with
:func:`quarantine_findings` and the source-level :func:`source_findings`). The checks, one
function of one episode each, live by concern: :mod:`.value_checks` (finite values, quaternion
norms, invalid steps), :mod:`.gripper_checks`, :mod:`.unit_checks` (angles, positions, the
state), :mod:`.command_checks` (action semantics, command = state, command timing) and
:mod:`.stream_checks` (timestamps, clock skew, blank and frozen streams); what they read and
emit is in :mod:`.episode`, the state's lag behind the command in :mod:`.command_lag`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import polars as pl

from ..dataset.shards import StepBlock, step_blocks
from ..dataset.verify import read_manifest
from ..engine import Engine, Needing, map_ordered
from .command_checks import check_action_semantics, check_command_is_state, check_command_timing
from .episode import EpisodeData, Finding
from .gripper_checks import check_gripper_agreement, check_gripper_range
from .stream_checks import check_clock_skew, check_frozen, check_timestamps
from .unit_checks import check_angle_units, check_position_scale, check_state_units
from .value_checks import check_finite, check_invalid_share, check_quaternion_norm

CHECKS: dict[str, Callable[[EpisodeData], Iterator[Finding]]] = {
    "finite": check_finite,
    "gripper_range": check_gripper_range,
    "gripper_agreement": check_gripper_agreement,
    "angle_units": check_angle_units,
    "position_scale": check_position_scale,
    "state_units": check_state_units,
    "action_semantics": check_action_semantics,
    "command_is_state": check_command_is_state,
    "command_timing": check_command_timing,
    "timestamps": check_timestamps,
    "clock_skew": check_clock_skew,
    "frozen": check_frozen,
    "quaternion_norm": check_quaternion_norm,
    "invalid_steps": check_invalid_share,
}


# checks that test the command (or the gripper command): skipped for a passive recording
COMMAND_CHECKS = (
    "gripper_range",
    "gripper_agreement",
    "angle_units",
    "position_scale",
    "action_semantics",
    "command_is_state",
    "command_timing",
    "quaternion_norm",
)


def episode_findings(ep: EpisodeData) -> Iterator[Finding]:
    """Every check on one episode; a passive recording gets the checks that need no command
    and one info finding saying that no command was logged."""
    if not ep.has_command:
        yield ep.finding(
            "command",
            "no_command",
            "info",
            None,
            "no command logged (a passive recording: the source config has no command "
            f"section): {', '.join(COMMAND_CHECKS)} not run; the label stage masks the action "
            "losses (no_command_logged)",
        )
    for name, check in CHECKS.items():
        if ep.has_command or name not in COMMAND_CHECKS:
            yield from check(ep)


def quarantine_findings(dataset: Path, source: str) -> Iterator[Finding]:
    """Inputs the restore of ``source`` rejected for reasons an audit reports (non-monotonic
    stamps)."""
    path = dataset / "quarantine.parquet"
    if not path.exists():
        return
    for row in pl.read_parquet(path).iter_rows(named=True):
        if "not monotonic" in row["reason"]:
            yield Finding(
                source,
                None,
                row["topic"] or "",
                "timestamp_monotonic",
                "severe",
                None,
                f"{row['input_path']}: {row['reason']}",
            )


def audit_dataset(
    dataset: Path,
    progress: Callable[[int, int], None] | None = None,
    engine: Engine | None = None,
    parents_per_item: int = 16,
) -> list[Finding]:
    """Run every check on every episode of a restored dataset. Work items are blocks of
    ``parents_per_item`` episodes (:func:`fierce_data.dataset.shards.step_blocks`), run in
    this process or on ``engine``; the findings are the same, in the same order, on any.
    The dataset is verified against its manifest first (VerifyError naming a changed file)."""
    source = read_manifest(dataset)["config"]["source"]
    episodes = pl.read_parquet(dataset / "*" / "episodes.parquet")
    rows = {row["parent_id"]: row for row in episodes.iter_rows(named=True)}
    jobs = [
        (block, [rows[p] for p in block.parents if p in rows])
        for split in sorted(set(episodes["split"]))
        for block in step_blocks(Path(dataset).absolute(), split, parents_per_item)
    ]
    results = map_ordered(engine, Needing.of(_audit_block, [dataset]), jobs)
    per_block, done = [], 0
    for found, count in results:
        per_block.extend(found)
        done += count
        if progress:
            progress(done, len(rows))
    findings = list(quarantine_findings(dataset, source)) + per_block
    findings += list(source_findings(findings))
    return sorted(findings, key=lambda f: (f.source, f.parent_id or "", f.check, f.field))


def _audit_block(job: tuple[StepBlock, list[dict]]) -> tuple[list[Finding], int]:
    """The findings of one block's episodes, and how many it checked."""
    block, episode_rows = job
    rows = {row["parent_id"]: row for row in episode_rows}
    found = []
    for parent, steps in block.episodes():
        if parent in rows:
            found.extend(episode_findings(EpisodeData.of(rows[parent], steps)))
    return found, len(rows)


def source_findings(findings: list[Finding]) -> Iterator[Finding]:
    """Conventions belong to a source: per-episode evidence too weak to flag alone (noisy
    episodes) is pooled. A source whose episodes' gripper agreement is negative in the
    median is flagged as a whole (parent_id null)."""
    by_source: dict[str, list[float]] = {}
    for f in findings:
        if f.check == "gripper_agreement" and f.value is not None:
            by_source.setdefault(f.source, []).append(f.value)
    for source, values in sorted(by_source.items()):
        median = float(np.median(values))
        if len(values) >= 3 and median < -0.2:
            yield Finding(
                source,
                None,
                "gripper_command",
                "gripper_agreement",
                "severe",
                median,
                f"across {len(values)} episodes with gripper motion the command and "
                f"the measured gripper anti-correlate (median r = {median:.2f}): the "
                "source's declared gripper convention looks inverted",
            )
