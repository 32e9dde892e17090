"""The default layout of an episode's recording: what happened, and why it is masked, without
configuring the viewer.

Three columns. Left, what the robot saw and what is known of the episode: every camera
(with the corpus videos matched to that camera's frames beside it), the ``/episode`` summary
(task, outcome, termination, the whole-trajectory samples' masks, the corpus videos) and one
text log of every event (findings with their evidence, quarantine records, invalid steps, the
episode's start and end, each corpus video's match). Middle, why: a state lane per loss of
each view (``supervised`` or ``masked: <reasons>`` at every window), the audit findings as
lanes over their time ranges, the progress and failure targets and, with a snapshot, the
evaluator's progress and risk, from a reward table the rewards and their terms, and with
corpus videos their per-frame match confidence and progress targets and their mask lanes.
Right, what the robot did: the executed command, the gripper's commanded and measured
closedness, the state, and in tabs the values as logged and the chunk at each decision (its
tensor, its planned and realized rows); the gripper's command dimension is drawn with the
gripper rather than beside the arm's, whose scale it would flatten. Views of entities an
episode lacks are left out; the side panels start collapsed and the time panel as its bar.

:func:`corpus_blueprint` lays out the corpus videos of a parent that is no episode the same
way: their frames, the summary and the events left; their progress targets and lanes middle.
"""

from __future__ import annotations

from collections.abc import Sequence

from .episode import Episode
from .scores import EvaluatorTrack


def entity_part(name: str) -> str:
    """A dimension or view name as one entity path part (rerun's escaping)."""
    import rerun as rr

    return rr.escape_entity_path_part(str(name))


def corpus_path(trajectory_id: str) -> str:
    """The entity under which a corpus video is shown (:mod:`.corpus_recording`)."""
    return f"/corpus/{entity_part(trajectory_id)}"


def video_view(video):
    """The view of a corpus video's frames (named with its marks), or None without frames."""
    import rerun.blueprint as rrb

    if video.frames is None:
        return None
    marks = f" ({', '.join(video.marks)})" if video.marks else ""
    return rrb.Spatial2DView(
        origin=f"{corpus_path(video.trajectory_id)}/video",
        name=f"corpus {video.trajectory_id}{marks}",
    )


def video_views(videos) -> list:
    """The time series and lanes of corpus videos: per-frame match confidence and progress
    targets in one view, the mask lanes in another (none without videos)."""
    import rerun.blueprint as rrb

    if not videos:
        return []
    paths = [corpus_path(v.trajectory_id) for v in videos]
    return [
        rrb.TimeSeriesView(
            origin="/corpus",
            contents=[f"{p}/{part}/**" for p in paths for part in ("match", "labels")],
            name="corpus videos: frame confidence, progress targets",
        ),
        rrb.StateTimelineView(
            origin="/corpus",
            contents=[f"{p}/why/**" for p in paths],
            name="corpus videos: why masked",
        ),
    ]


def episode_blueprint(episode: Episode, tracks: Sequence[EvaluatorTrack] = ()):
    """The :mod:`rerun.blueprint` layout of ``episode``'s recording."""
    import rerun.blueprint as rrb

    cameras = []
    for view in episode.views:
        camera = rrb.Spatial2DView(origin=f"/camera/{entity_part(view)}", name=view)
        beside = [video_view(v) for v in episode.videos if v.record.view == view]
        beside = [b for b in beside if b is not None]
        cameras.append(rrb.Horizontal(camera, *beside) if beside else camera)
    left = [
        rrb.Grid(*cameras) if len(cameras) > 1 else cameras[0] if cameras else None,
        rrb.TextDocumentView(origin="/episode", name="episode"),
        rrb.TextLogView(origin="/", name="events: findings, quarantine, invalid steps"),
    ]
    has_samples = not episode.own_samples().is_empty()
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
        *video_views(episode.videos),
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
    return _columns(left, middle, right)


def corpus_blueprint(parent):
    """The layout of the recording of a :class:`.corpus.CorpusParent`: its videos, the summary
    and the events left; the videos' progress targets and mask lanes middle."""
    import rerun.blueprint as rrb

    videos = [v for v in (video_view(v) for v in parent.videos) if v is not None]
    left = [
        rrb.Grid(*videos) if len(videos) > 1 else videos[0] if videos else None,
        rrb.TextDocumentView(origin="/episode", name="corpus videos without a parent"),
        rrb.TextLogView(origin="/", name="events"),
    ]
    return _columns(left, video_views(parent.videos), [])


def _columns(*columns):
    """Each column of views that holds one, side by side; the side panels collapsed."""
    import rerun.blueprint as rrb

    shown = [
        rrb.Vertical(*[v for v in column if v is not None])
        for column in columns
        if any(v is not None for v in column)
    ]
    return rrb.Blueprint(
        rrb.Horizontal(*shown, column_shares=[1.0, 1.2, 1.2][: len(shown)]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"),
    )
