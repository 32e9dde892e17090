"""The default layout of an episode's recording: what happened, and why it is masked, without
configuring the viewer.

Three columns. Left, what the robot saw and what is known of the episode: every camera, the
``/episode`` summary (task, outcome, termination, the whole-trajectory samples' masks) and
one text log of every event (findings with their evidence, quarantine records, invalid steps,
the episode's start and end). Middle, why: a state lane per loss of each view (``supervised``
or ``masked: <reasons>`` at every window), the audit findings as lanes over their time ranges,
the progress and failure targets and, with a snapshot, the evaluator's progress and risk,
and from a reward table the rewards and their terms.
Right, what the robot did: the executed command, the gripper's commanded and measured
closedness, the state, and in tabs the values as logged and the chunk at each decision (its
tensor, its planned and realized rows); the gripper's command dimension is drawn with the
gripper rather than beside the arm's, whose scale it would flatten. Views of entities an
episode lacks are left out; the side panels start collapsed and the time panel as its bar.
"""

from __future__ import annotations

from collections.abc import Sequence

from .episode import Episode
from .scores import EvaluatorTrack


def entity_part(name: str) -> str:
    """A dimension or view name as one entity path part (rerun's escaping)."""
    import rerun as rr

    return rr.escape_entity_path_part(str(name))


def episode_blueprint(episode: Episode, tracks: Sequence[EvaluatorTrack] = ()):
    """The :mod:`rerun.blueprint` layout of ``episode``'s recording."""
    import rerun.blueprint as rrb

    cameras = [
        rrb.Spatial2DView(origin=f"/camera/{entity_part(view)}", name=view)
        for view in episode.views
    ]
    left = [
        rrb.Grid(*cameras) if len(cameras) > 1 else cameras[0] if cameras else None,
        rrb.TextDocumentView(origin="/episode", name="episode"),
        rrb.TextLogView(origin="/", name="events: findings, quarantine, invalid steps"),
    ]
    has_samples = episode.samples is not None and not episode.samples.is_empty()
    middle = [
        rrb.StateTimelineView(origin="/why", name="why masked: per view and loss")
        if has_samples
        else None,
        rrb.StateTimelineView(origin="/audit", name="audit findings over their time")
        if episode.findings
        else None,
        rrb.TimeSeriesView(origin="/targets", name="progress and failure targets")
        if has_samples
        else None,
        rrb.TimeSeriesView(origin="/evaluator", name="evaluator progress and risk")
        if tracks
        else None,
        rrb.TimeSeriesView(origin="/rewards", name="rewards and their terms")
        if episode.rewards is not None and not episode.rewards.is_empty()
        else None,
    ]
    steps = episode.steps.columns
    gripper_dims = [
        f"- /command/canonical/{entity_part(name)}"
        for name, kind in zip(
            episode.row["command_names"] or [], episode.audit_view().kinds(), strict=False
        )
        if kind == "gripper"
    ]
    right = [
        rrb.TimeSeriesView(
            origin="/command/canonical",
            contents=["$origin/**", *gripper_dims],
            name="command (canonical; the gripper's below)",
        )
        if "command" in steps
        else None,
        rrb.TimeSeriesView(origin="/gripper", name="gripper closedness: commanded, measured"),
        rrb.TimeSeriesView(origin="/state/canonical", name="state (canonical)"),
        rrb.Tabs(
            *[
                view
                for view in (
                    rrb.TimeSeriesView(origin="/state/logged", name="state as logged"),
                    rrb.TimeSeriesView(origin="/gripper_raw", name="gripper as logged"),
                    rrb.TimeSeriesView(origin="/command/logged", name="command as logged")
                    if "command" in steps
                    else None,
                    rrb.TensorView(origin="/command/chunk", name="chunk at the decision")
                    if "chunk" in steps
                    else None,
                    rrb.TimeSeriesView(
                        origin="/command/chunk_rows", name="chunk rows: planned, realized"
                    )
                    if "chunk" in steps
                    else None,
                )
                if view is not None
            ]
        ),
    ]
    columns = [
        rrb.Vertical(*[v for v in column if v is not None])
        for column in (left, middle, right)
        if any(v is not None for v in column)
    ]
    return rrb.Blueprint(
        rrb.Horizontal(*columns, column_shares=[1.0, 1.2, 1.2][: len(columns)]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"),
    )
