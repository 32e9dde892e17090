"""``fierce view``: one episode as a rerun recording (the ``[view]`` extra, rerun-sdk 0.33).

Everything is sent with ``send_columns`` on one timeline, :data:`~.columns.TIMELINE`: the
episode's own clock, the time since its first step (``start_ns``), so the recording has no
other timeline. Step values are placed at their step's ``timestamp_ns``, samples at their
anchor's, findings at their ``first_ns`` / ``last_ns``. Entities (``<view>`` a camera,
``<loss>`` an evaluator loss, ``<name>`` a dimension name):

* ``/camera/<view>``: each step's encoded frame, as logged (JPEG or PNG); none where null.
* ``/command/canonical/<name>`` and ``/command/logged/<raw name>``: the executed command, and
  the same undone to its logged units (:mod:`.logged`; absent where a rotation was converted).
* ``/command/chunk``: at each decision, the chunk A_t (H x D tensor, rows past the planned
  ones NaN, as stored); ``/command/chunk_rows/planned`` and ``/realized``: its planned rows
  and realized length l.
* ``/state/canonical/<name>``, ``/state/logged/<name>``: the state, canonical and as logged.
* ``/gripper/commanded``, ``/gripper/measured`` (closedness, 0 open, 1 closed) and
  ``/gripper_raw/commanded``, ``/gripper_raw/measured`` (the raw values the table keeps, or
  the commanded one undone from its convention).
* ``/steps/invalid``: a text log line at each invalid step with its reason.
* ``/audit/<k>_<check>``: each finding as a state lane (``severity: check (field)`` from its
  first to its last time, the whole episode without a time range) and a text log line with its
  evidence; ``/quarantine``: the quarantine records of the episode's input, as text log lines.
* ``/why/<view>/<loss>`` (with samples of its own views): a state lane per loss, at each
  window anchor ``supervised`` or ``masked: <reasons>``; ``/targets/<view>/progress``,
  ``/failure``: the window targets; ``/targets/<view>/trajectory_progress``: the trajectory
  sample's per-frame progress targets at the steps its frames show.
* ``/corpus/<id>/...`` (with corpus videos matched to it): each video's frames at the parent
  times they were matched to, its match and its labels (:mod:`.corpus_recording`).
* ``/evaluator/<view>/progress``, ``/risk``, ``/failure_logit`` (with scores).
* ``/rewards/<view>/reward`` and ``/rewards/<view>/<term>`` (a reward table): each decision
  transition's reward and terms, none where excluded; ``/rewards/<view>/excluded``: why.
* ``/episode``: a Markdown summary (:mod:`.summary`); ``/episode/events``: its start and its
  end with the outcome.

:func:`write_corpus_recording` writes the corpus videos of a parent that is no episode (a
video no parent accepted, and its near-duplicates) on the videos' own clock instead: the
``/corpus/<id>/...`` entities and the ``/episode`` summary.

The recording is written to a temporary file beside ``out`` and renamed when complete;
``--spawn`` starts rerun's viewer (the one installed beside this Python, else the first on
``PATH``) and streams the same data to it, waiting at most :data:`VIEWER_TIMEOUT_S` for it.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import polars as pl

from ..dataset.schema import camera_column
from ..dataset.shards import atomic_path
from .blueprint import corpus_blueprint, entity_part, episode_blueprint
from .columns import MEDIA_TYPES, mask_lanes, scalars, state_changes, text_log, time_column
from .corpus import CorpusParent
from .corpus_recording import send_videos
from .episode import Episode
from .logged import gripper_raw, logged_command, logged_state
from .scores import EvaluatorTrack
from .sources import ViewError
from .summary import corpus_parent_markdown, outcome_of, summary_markdown

LEVELS = {"severe": "ERROR", "warning": "WARN", "info": "INFO"}
VIEWER_TIMEOUT_S = 60.0  # how long a spawned viewer may take to take the data


def write_recording(
    episode: Episode,
    out: Path | None = None,
    spawn: bool = False,
    tracks: Sequence[EvaluatorTrack] = (),
) -> None:
    """Send ``episode`` (its corpus videos, and its evaluator ``tracks``) to an ``.rrd`` file
    at ``out``, to a rerun viewer started for it (``spawn``), or both, with
    :func:`.blueprint.episode_blueprint` as the default layout."""
    blueprint = episode_blueprint(episode, tracks)
    _write(episode.parent_id, blueprint, lambda rec: _send(rec, episode, tracks), out, spawn)


def write_corpus_recording(
    parent: CorpusParent, out: Path | None = None, spawn: bool = False
) -> None:
    """Send the corpus videos of ``parent`` (a parent that is no episode) as
    :func:`write_recording` sends an episode, with :func:`.blueprint.corpus_blueprint`."""
    import rerun as rr

    def send(rec) -> None:
        document = corpus_parent_markdown(parent)
        rec.log("/episode", rr.TextDocument(document, media_type="text/markdown"), static=True)
        send_videos(rec, parent, parent.videos, parent.end_ns)

    _write(parent.parent_id, corpus_blueprint(parent), send, out, spawn)


def _write(recording_id: str, blueprint, send: Callable, out: Path | None, spawn: bool) -> None:
    import rerun as rr

    recording = rr.RecordingStream("fierce_view", recording_id=recording_id)
    if out is None:
        _spawn_viewer(recording, blueprint, connect=True)
        send(recording)
        recording.flush(timeout_sec=VIEWER_TIMEOUT_S)
        return
    with atomic_path(out) as temporary:
        sinks = [rr.FileSink(temporary)]
        if spawn:
            _spawn_viewer(recording, blueprint, connect=False)
            sinks.append(rr.GrpcSink())
        recording.set_sinks(*sinks, default_blueprint=blueprint)
        send(recording)
        recording.flush(timeout_sec=VIEWER_TIMEOUT_S if spawn else 1e38)
        recording.disconnect()


def _spawn_viewer(recording, blueprint, connect: bool) -> None:
    """Start rerun's viewer: the one installed beside this Python (a virtualenv's ``bin``,
    found without the environment activated), else the first on ``PATH``."""
    import rerun as rr

    beside = Path(sys.executable).parent / "rerun"
    try:
        rr.spawn(
            connect=connect,
            hide_welcome_screen=True,
            default_blueprint=blueprint,
            recording=recording,
            executable_path=str(beside) if beside.is_file() else None,
        )
    except RuntimeError as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ViewError(f"cannot start the rerun viewer: {first}") from None


def _send(rec, episode: Episode, tracks: Sequence[EvaluatorTrack]) -> None:
    _send_summary(rec, episode)
    _send_steps(rec, episode)
    _send_findings(rec, episode)
    if not episode.own_samples().is_empty():
        _send_samples(rec, episode)
    send_videos(rec, episode, episode.videos, int(episode.row["end_ns"]))
    for track in tracks:
        _send_track(rec, episode, track)
    if episode.rewards is not None and not episode.rewards.is_empty():
        _send_rewards(rec, episode)


# -- steps ---------------------------------------------------------------------------------


def _send_steps(rec, episode: Episode) -> None:
    import rerun as rr

    steps, row = episode.steps, episode.row
    stamps = steps["timestamp_ns"].to_numpy()
    for view, encoding in zip(episode.views, row["camera_formats"] or [], strict=False):
        column = steps[camera_column(view)]
        keep = column.is_not_null().to_numpy()
        if keep.any():
            rec.send_columns(
                f"/camera/{entity_part(view)}",
                indexes=[time_column(episode, stamps[keep])],
                columns=rr.EncodedImage.columns(
                    blob=column.filter(column.is_not_null()).to_list(),
                    media_type=[MEDIA_TYPES.get(encoding, "image/jpeg")] * int(keep.sum()),
                ),
            )
    data = episode.audit_view()
    if "state" in steps.columns:
        state = data.matrix("state")
        logged = logged_state(state, row["state_convention"])
        for i, name in enumerate(row["state_names"] or []):
            part = entity_part(name)
            scalars(rec, episode, f"/state/canonical/{part}", stamps, state[:, i], name)
            scalars(rec, episode, f"/state/logged/{part}", stamps, logged[:, i], name)
    if "command" in steps.columns:
        _send_command(rec, episode, data, stamps)
    _send_gripper(rec, episode, data, stamps)
    invalid = steps.filter(~pl.col("valid"))
    text_log(
        rec,
        episode,
        "/steps/invalid",
        invalid["timestamp_ns"].to_numpy(),
        [f"step {s} invalid: {r}" for s, r in invalid.select("step", "invalid_reason").iter_rows()],
        ["WARN"] * invalid.height,
    )


def _send_command(rec, episode: Episode, data, stamps: np.ndarray) -> None:
    import rerun as rr

    command = data.matrix("command")
    for i, name in enumerate(episode.row["command_names"] or []):
        path = f"/command/canonical/{entity_part(name)}"
        scalars(rec, episode, path, stamps, command[:, i], name)
    logged = logged_command(command, data.convention)
    if logged is not None:
        for i, name in enumerate(data.convention["raw_names"]):
            path = f"/command/logged/{entity_part(name)}"
            scalars(rec, episode, path, stamps, logged[:, i], name)
    decisions = episode.steps.filter(pl.col("decision").fill_null(False))
    times = decisions["timestamp_ns"].to_numpy()
    for name in ("planned", "length"):
        label = "realized" if name == "length" else name
        values = decisions[f"chunk_{name}"].cast(pl.Float64).fill_null(np.nan).to_numpy()
        scalars(rec, episode, f"/command/chunk_rows/{label}", times, values, label)
    for stamp, chunk in decisions.select("timestamp_ns", "chunk").iter_rows():
        if chunk is None:
            continue
        tensor = rr.datatypes.TensorData(
            array=np.asarray(chunk, dtype=np.float32), dim_names=["row", "dim"]
        )
        rec.send_columns(
            "/command/chunk",
            indexes=[time_column(episode, [stamp])],
            columns=rr.Tensor.columns(data=[tensor]),
        )


def _send_gripper(rec, episode: Episode, data, stamps: np.ndarray) -> None:
    steps = episode.steps
    commanded = data.gripper_command() if data.has_command else None
    if commanded is not None:
        scalars(rec, episode, "/gripper/commanded", stamps, commanded, "commanded closedness")
        if "gripper_command_raw" in steps.columns:
            raw = data.column("gripper_command_raw")
        else:
            raw = gripper_raw(commanded, data.gripper_convention())
        scalars(rec, episode, "/gripper_raw/commanded", stamps, raw, "commanded (raw)")
    if "gripper_state" in steps.columns:
        measured = data.column("gripper_state")
        scalars(rec, episode, "/gripper/measured", stamps, measured, "measured closedness")
    if "gripper_state_raw" in steps.columns:
        raw = data.column("gripper_state_raw")
        scalars(rec, episode, "/gripper_raw/measured", stamps, raw, "measured (raw)")


# -- findings and quarantine -----------------------------------------------------------------


def finding_path(index: int, finding: dict) -> str:
    """The entity of the ``index``-th finding of an episode (in the audit's order)."""
    return f"/audit/{index:02d}_{entity_part(finding['check'])}"


def _send_findings(rec, episode: Episode) -> None:
    start, end = episode.start_ns, int(episode.row["end_ns"])
    for index, finding in enumerate(episode.findings):
        path = finding_path(index, finding)
        first = finding["first_ns"] if finding["first_ns"] is not None else start
        last = finding["last_ns"] if finding["last_ns"] is not None else end
        lane = f"{finding['severity']}: {finding['check']} ({finding['field']})"
        state_changes(rec, episode, path, [first, last], [lane, ""])
        value = "" if finding["value"] is None else f" [value {finding['value']:g}]"
        whole = "" if finding["parent_id"] else " (about the whole source)"
        text = f"{lane}{whole}: {finding['evidence']}{value}"
        text_log(rec, episode, path, [first], [text], [LEVELS.get(finding["severity"], "INFO")])
    records = episode.quarantine
    text_log(
        rec,
        episode,
        "/quarantine",
        [start] * len(records),
        [
            f"quarantined from this input: episode {r['episode_key']}, {r['stage']}"
            f"{' ' + r['topic'] if r['topic'] else ''}"
            f"{' ' + r['field'] if r['field'] else ''}: {r['reason']}"
            for r in records
        ],
        ["WARN"] * len(records),
    )


# -- samples ---------------------------------------------------------------------------------


def _send_samples(rec, episode: Episode) -> None:
    samples = episode.own_samples()
    end = int(episode.row["end_ns"])
    for (view,), windows in samples.filter(pl.col("sample_kind") == "window").group_by(
        "view", maintain_order=True
    ):
        part = entity_part(view or "no-camera")
        stamps = windows["timestamp_ns"].to_list()
        mask_lanes(rec, episode, f"/why/{part}", windows, end)
        for target in ("progress", "failure"):
            values = windows[f"{target}_target"].cast(pl.Float64).fill_null(np.nan).to_numpy()
            path = f"/targets/{part}/{target}"
            scalars(rec, episode, path, stamps, values, f"{target} target")
        trajectory = samples.filter(
            (pl.col("sample_kind") == "trajectory") & (pl.col("view") == view)
        )
        for row in trajectory.iter_rows(named=True):
            _send_trajectory_targets(rec, episode, part, row)


def _send_trajectory_targets(rec, episode: Episode, part: str, sample: dict) -> None:
    """A trajectory sample's per-frame progress targets at the steps its frames show."""
    stamps = dict(episode.steps.select("step", "timestamp_ns").iter_rows())
    frames = zip(sample["window_steps"] or [], sample["progress_targets"] or [], strict=False)
    pairs = [(stamps[s], t) for s, t in frames if s in stamps and t is not None]
    if pairs:
        times, values = zip(*pairs, strict=True)
        path = f"/targets/{part}/trajectory_progress"
        scalars(rec, episode, path, times, values, "trajectory progress target")


def _send_track(rec, episode: Episode, track: EvaluatorTrack) -> None:
    part = entity_part(track.view or "no-camera")
    for name, values in (
        ("progress", track.progress),
        ("risk", track.risk),
        ("failure_logit", track.failure_logits),
    ):
        path = f"/evaluator/{part}/{name}"
        scalars(rec, episode, path, track.timestamps_ns, values, f"evaluator {name}")


def _send_rewards(rec, episode: Episode) -> None:
    """The reward table's rows at their decisions: the reward and each of its terms (no point
    where one is null: an excluded transition), and why a transition was excluded."""
    rewards = episode.rewards
    names = ["reward", *[c for c in rewards.columns if c.endswith("_term")]]
    for (view,), rows in rewards.group_by("view", maintain_order=True):
        part = entity_part(view or "no-camera")
        stamps = rows["timestamp_ns"].to_numpy()
        for name in names:
            values = rows[name].cast(pl.Float64).fill_null(np.nan).to_numpy()
            scalars(rec, episode, f"/rewards/{part}/{name}", stamps, values, name)
        excluded = rows.filter(pl.col("excluded").is_not_null())
        text_log(
            rec,
            episode,
            f"/rewards/{part}/excluded",
            excluded["timestamp_ns"].to_numpy(),
            [f"transition excluded from the update: {r}" for r in excluded["excluded"]],
            ["WARN"] * excluded.height,
        )


# -- summary ---------------------------------------------------------------------------------


def _send_summary(rec, episode: Episode) -> None:
    import rerun as rr

    row = episode.row
    outcome, termination = outcome_of(episode)
    rec.log(
        "/episode",
        rr.TextDocument(summary_markdown(episode), media_type="text/markdown"),
        static=True,
    )
    verified = "verified" if row["outcome_verified"] else "not verified"
    y = "unknown" if outcome is None else str(outcome)
    text_log(
        rec,
        episode,
        "/episode/events",
        [episode.start_ns, int(row["end_ns"])],
        [
            f"start: {row['task'] or '(no task)'}",
            f"end: termination {termination}, outcome y = {y} ({verified}; the log "
            f"reported {row['outcome_reported'] or 'nothing'})",
        ],
        ["INFO", "INFO"],
    )
