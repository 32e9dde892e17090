"""``fierce view`` and ``fierce report`` against the files they show.

A recording is read back with rerun's own reader (``rerun.experimental.RrdReader``, which
replaced ``rerun.dataframe.load_recording`` in rerun 0.32): its entities hold what the step
shards, the audit and the sample shards hold, on one timeline of the episode's own clock, with
a snapshot its progress and risk are what ``fierce evaluate``'s scorer gives, and from a reward
table its rewards are the table's. A report is
rendered by headless Chromium, its links lead to files beside it, and its numbers are
``fierce masks``' tables and the audit's ``report.json``.
"""

from __future__ import annotations

import json
import re
import shlex
import shutil
import subprocess
from collections import defaultdict
from dataclasses import replace
from html.parser import HTMLParser
from pathlib import Path

import cv2
import numpy as np
import polars as pl
import pytest
from typer.testing import CliRunner

from cli.main import app
from fierce_data.audit.checks import audit_dataset
from fierce_data.audit.report import write_report as write_audit
from fierce_data.demo import run_demo
from fierce_data.label.masks import mask_table, reason_counts
from fierce_data.label.rules import LOSSES
from fierce_data.label.run import label_dataset
from fierce_data.restore.run import restore
from fierce_data.sim.reaching import ReachingEpisode, write_reaching_log
from fierce_data.view.columns import TIMELINE, mask_state

from .conftest import config_with, episodes_of, steps_of
from .robometer_corpus import corpus_frames, encode_mp4, parent_videos, retime, write_metadata

runner = CliRunner()
BROKEN = "broken"  # a log the restore quarantines as a whole input


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """The demo's dataset and samples."""
    return run_demo(tmp_path_factory.mktemp("view-demo") / "demo")


@pytest.fixture(scope="module")
def frozen(tmp_path_factory):
    """A reaching log whose camera freezes while the arm moves (a severe finding over a time
    range, which masks the windows that reach into it) restored beside a broken log (a
    quarantined input), audited and labelled: (dataset, samples)."""
    root = tmp_path_factory.mktemp("view-frozen")
    logs = root / "logs"
    logs.mkdir()
    settling = ReachingEpisode(seed=0, duration_s=3.0, hold_s=2.0)
    moving = replace(settling, freeze_camera_after_s=1.2, freeze_camera_until_s=2.0)
    write_reaching_log(logs, "frozen", "ros2_mcap", moving)
    write_reaching_log(logs, "live", "ros2_mcap", replace(settling, seed=1))
    (logs / f"{BROKEN}.bag").write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 64)
    dataset = root / "dataset"
    restore([logs], config_with(), dataset)
    write_audit(dataset, audit_dataset(dataset))
    label_dataset(dataset, root / "samples")
    return dataset, root / "samples"


# -- reading a recording back with rerun's reader -------------------------------------------


class Recording:
    """The temporal and static rows of every entity of an .rrd, as rerun's reader gives
    them (one record batch per chunk)."""

    def __init__(self, path: Path, output: str = ""):
        from rerun.experimental import RrdReader

        reader = RrdReader(path)
        self.path, self.output = path, output  # and what the command printed
        self.blueprints = reader.blueprints()
        self.timelines: set[str] = set()
        self.rows: dict[str, list[dict]] = defaultdict(list)
        self.static: dict[str, dict] = defaultdict(dict)
        for chunk in reader.store().stream():
            batch = chunk.to_record_batch()
            if chunk.is_static:
                for row in batch.to_pylist():
                    self.static[chunk.entity_path].update(row)
                continue
            self.timelines.update(chunk.timeline_names)
            times = batch.column(TIMELINE).cast("int64").to_pylist()
            for time, row in zip(times, batch.to_pylist(), strict=True):
                self.rows[chunk.entity_path].append({**row, TIMELINE: time})
        for rows in self.rows.values():
            rows.sort(key=lambda r: r[TIMELINE])

    def series(self, entity: str, component: str) -> tuple[list[int], list]:
        """(times in ns since the episode's start, the first instance of ``component``) of
        every row of ``entity`` that holds it."""
        rows = [r for r in self.rows[entity] if r.get(component) is not None]
        return [r[TIMELINE] for r in rows], [r[component][0] for r in rows]

    def layout(self) -> dict[str, dict]:
        """The default blueprint's parts by entity (``view/<id>``, ``container/<id>``, as a
        container lists its contents): the components logged on each."""
        from rerun.experimental import RrdReader

        reader = RrdReader(self.path)
        parts: dict[str, dict] = defaultdict(dict)
        for chunk in reader.store(store=reader.blueprints()[0]).stream():
            for row in chunk.to_record_batch().to_pylist():
                found = {k: v for k, v in row.items() if v is not None}
                parts[chunk.entity_path.lstrip("/")].update(found)
        return parts


def record(tmp_path: Path, directory: Path, parent: str, *extra: str) -> Recording:
    out = tmp_path / "episode.rrd"
    result = runner.invoke(app, ["view", str(directory), "-e", parent, "-o", str(out), *extra])
    assert result.exit_code == 0, result.output
    assert "recording:" in result.output and out.is_file()
    return Recording(out, result.output)


def floats(values) -> np.ndarray:
    return np.asarray(values, dtype=np.float64)


def demo_parent(demo) -> str:
    """A train parent of the demo with windows that supervise its failure (y = 0)."""
    windows = pl.read_parquet(demo.samples / "train" / "samples-*.parquet").filter(
        pl.col("sample_kind") == "window"
    )
    failed = windows.filter((pl.col("outcome") == 0) & (pl.col("mask_failure") == 1))
    return failed["parent_id"].sort()[0]


# -- the recording --------------------------------------------------------------------------


def test_the_recording_holds_a_demo_episode_as_its_shards_and_samples_do(demo, tmp_path):
    parent = demo_parent(demo)
    rec = record(tmp_path, demo.samples, parent)
    episode = (
        pl.read_parquet(demo.dataset / "*" / "episodes.parquet")
        .filter(pl.col("parent_id") == parent)
        .row(0, named=True)
    )
    steps = steps_of(demo.dataset).filter(pl.col("parent_id") == parent)
    start = episode["start_ns"]
    assert rec.timelines == {TIMELINE} and rec.blueprints  # one clock, a default layout

    # every camera frame, byte for byte, at its step
    frames = steps.filter(pl.col("camera_corner").is_not_null())
    times, blobs = rec.series("/camera/corner", "EncodedImage:blob")
    assert len(blobs) == frames.height == episode["num_steps"]
    assert [bytes(b) for b in blobs] == frames["camera_corner"].to_list()
    assert times == (frames["timestamp_ns"] - start).to_list()

    # the canonical command per dimension, and as logged (cm: 100 x the metres)
    command = np.array(steps["command"].to_list(), dtype=np.float64)
    for i, name in enumerate(episode["command_names"]):
        times, values = rec.series(f"/command/canonical/{name}", "Scalars:scalars")
        assert times == (steps["timestamp_ns"] - start).to_list()
        assert np.array_equal(floats(values), command[:, i])
    _, logged = rec.series("/command/logged/dx", "Scalars:scalars")
    assert np.allclose(floats(logged), command[:, 0] * 100, rtol=1e-12)

    # the chunk at each decision (NaN rows past the planned ones) and its realized length
    decisions = steps.filter(pl.col("decision"))
    times, tensors = rec.series("/command/chunk", "Tensor:data")
    assert times == (decisions["timestamp_ns"] - start).to_list()
    for tensor, chunk in zip(tensors, decisions["chunk"].to_list(), strict=True):
        assert tensor["shape"] == [episode["horizon"], len(episode["command_names"])]
        stored = np.asarray(chunk, dtype=np.float32).ravel()
        assert np.array_equal(np.asarray(tensor["buffer"], np.float32), stored, equal_nan=True)
    _, realized = rec.series("/command/chunk_rows/realized", "Scalars:scalars")
    _, planned = rec.series("/command/chunk_rows/planned", "Scalars:scalars")
    assert realized == decisions["chunk_length"].cast(pl.Float64).to_list()
    assert planned == decisions["chunk_planned"].cast(pl.Float64).to_list()

    # the state (none at invalid steps: a null is no point), canonical and as logged
    valid = steps.filter(pl.col("state").is_not_null())
    state = np.array(valid["state"].to_list(), dtype=np.float64)
    for i, name in enumerate(episode["state_names"]):
        for kind in ("canonical", "logged"):
            times, values = rec.series(f"/state/{kind}/{name}", "Scalars:scalars")
            assert times == (valid["timestamp_ns"] - start).to_list()
            assert np.array_equal(floats(values), state[:, i])  # declared in metres

    # the gripper: commanded closedness (the command's grip dimension), measured closedness
    _, commanded = rec.series("/gripper/commanded", "Scalars:scalars")
    grip = episode["command_names"].index("grip")
    assert np.array_equal(floats(commanded), command[:, grip])
    _, measured = rec.series("/gripper/measured", "Scalars:scalars")
    assert measured == valid["gripper_state"].cast(pl.Float64).to_list()

    # per-loss masks with their reasons at every window, and the targets
    samples = pl.read_parquet(demo.samples / episode["split"] / "samples-*.parquet").filter(
        pl.col("parent_id") == parent
    )
    windows = samples.filter(pl.col("sample_kind") == "window")
    for loss in LOSSES:
        times, states = rec.series(f"/why/corner/{loss}", "StateChange:state")
        expected = [
            mask_state(m, r)
            for m, r in windows.select(f"mask_{loss}", f"reason_{loss}").iter_rows()
        ]
        assert states == [*expected, ""]  # a lane per loss, closed at the episode's end
        assert times[:-1] == (windows["timestamp_ns"] - start).to_list()
        assert times[-1] == episode["end_ns"] - start
    _, targets = rec.series("/targets/corner/failure", "Scalars:scalars")
    assert targets == windows["failure_target"].drop_nulls().cast(pl.Float64).to_list()
    assert set(targets) == {1.0}  # a failure: 1 - y

    # the findings over the whole episode (the demo's have no time range) and the outcome
    findings = pl.read_parquet(demo.dataset / "audit" / "findings.parquet").filter(
        pl.col("parent_id") == parent
    )
    lanes = sorted(e for e in rec.rows if e.startswith("/audit/"))
    assert len(lanes) == findings.height > 0
    for entity, finding in zip(lanes, findings.iter_rows(named=True), strict=True):
        times, states = rec.series(entity, "StateChange:state")
        lane = f"{finding['severity']}: {finding['check']} ({finding['field']})"
        assert states == [lane, ""] and times == [0, episode["end_ns"] - start]
    summary = rec.static["/episode"]["TextDocument:text"][0]
    assert f"**termination** {windows['termination'][0]}" in summary
    assert "**outcome** 0" in summary


def test_a_frozen_camera_is_a_lane_over_its_frames_and_masks_the_windows_reaching_into_it(
    frozen, tmp_path
):
    dataset, samples = frozen
    [finding] = (
        pl.read_parquet(dataset / "audit" / "findings.parquet")
        .filter(pl.col("severity") == "severe")
        .to_dicts()
    )
    assert finding["check"] == "frozen_stream" and finding["first_ns"] is not None
    parent = finding["parent_id"]
    rec = record(tmp_path, samples, parent)
    start = pl.read_parquet(dataset / "*" / "episodes.parquet").filter(
        pl.col("parent_id") == parent
    )["start_ns"][0]
    [entity] = [e for e in rec.rows if e.endswith("_frozen_stream")]
    times, states = rec.series(entity, "StateChange:state")
    assert times == [finding["first_ns"] - start, finding["last_ns"] - start]
    assert states == ["severe: frozen_stream (camera_front)", ""]
    _, logs = rec.series(entity, "TextLog:text")
    assert logs == [
        f"severe: frozen_stream (camera_front): {finding['evidence']} [value {finding['value']:g}]"
    ]
    windows = pl.read_parquet(samples / "*" / "samples-*.parquet").filter(
        (pl.col("parent_id") == parent) & (pl.col("sample_kind") == "window")
    )
    times, states = rec.series("/why/front/progress", "StateChange:state")
    corrupt = [t for t, s in zip(times, states, strict=True) if "observation_corrupt" in s]
    marked = windows.filter(pl.col("reason_progress").str.contains("observation_corrupt"))
    assert corrupt == (marked["timestamp_ns"] - start).to_list() and corrupt
    # the gripper command's raw value is the table's, beside its closedness
    steps = steps_of(dataset).filter(pl.col("parent_id") == parent)
    _, raw = rec.series("/gripper_raw/commanded", "Scalars:scalars")
    assert raw == steps["gripper_command_raw"].drop_nulls().cast(pl.Float64).to_list()


def test_a_quarantined_input_is_named_with_its_reason(frozen, tmp_path):
    dataset, _ = frozen
    out = tmp_path / "unused.rrd"
    result = runner.invoke(app, ["view", str(dataset), "-e", BROKEN, "-o", str(out)])
    assert result.exit_code == 2
    [line] = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert "its input was quarantined" in line and "broken.bag" in line
    assert "ingest: not a readable" in line
    assert not out.exists()


def test_the_evaluator_scores_in_the_recording_are_fierce_evaluates(scored_sample, tmp_path):
    from fierce_train.evaluator.scoring import failure_logits
    from fierce_train.evaluator.snapshot import load_snapshot

    samples, snapshot, _ = scored_sample
    windows = pl.read_parquet(samples / "test" / "samples-*.parquet").filter(
        pl.col("sample_kind") == "window"
    )
    parent = windows["parent_id"].sort()[0]
    rec = record(tmp_path, samples, parent, "--snapshot", str(snapshot), "--device", "cpu")
    loaded = load_snapshot(snapshot)
    [run] = [
        r
        for r in failure_logits(loaded.model, samples, "test", "cpu")
        if r["trajectory_id"] == parent
    ]
    times, progress = rec.series("/evaluator/corner/progress", "Scalars:scalars")
    assert np.allclose(floats(progress), run["progress"].astype(np.float64), rtol=0, atol=1e-6)
    assert np.allclose(np.array(times) / 1e9, run["decision_times_s"], atol=1e-9)
    _, risk = rec.series("/evaluator/corner/risk", "Scalars:scalars")
    assert np.allclose(floats(risk), loaded.calibrator.apply(run["failure_logits"]), atol=1e-6)
    assert rec.rows["/episode/events"][0][TIMELINE] == 0  # the episode's start is the zero


# -- corpus videos ------------------------------------------------------------------------

SOURCE = "metaworld_peg_insert_side"  # the demo's source
MARKS = {"plain": "", "rewound": "video_rewound", "mirrored": "video_mirrored"}
LOST = ("elsewhere", "elsewhere_copy")  # one execution of a lab the dataset has no parent of


@pytest.fixture(scope="module")
def corpus(demo, tmp_path_factory):
    """The demo's dataset labelled with a Robometer corpus by ``fierce label --robometer``:
    three videos of one parent (plain, rewound: forward then back, mirrored), each matched
    to it with its mark, and two re-encodes of another parent's frames from a lab whose
    source the dataset lacks, which no parent accepts (one near-duplicate group).
    (samples, corpus root, parent id)."""
    root = tmp_path_factory.mktemp("view-corpus")
    videos = parent_videos(demo.dataset, "corner")
    parent, other = [videos[k] for k in sorted(videos) if len(videos[k].frames) >= 40][:2]
    shown = {
        "plain": retime(len(parent.frames), 10.0, 15.0),
        "rewound": np.concatenate([forward := retime(40, 10.0, 15.0), forward[-2::-1]]),
        "mirrored": np.arange(40),
    }
    rows = []
    for name, steps in [*shown.items(), *((n, np.arange(30)) for n in LOST)]:
        lost = name in LOST
        keep = 0.95 if name == LOST[1] else 0.9
        frames = corpus_frames(other if lost else parent, steps, keep=keep)
        if name == "mirrored":
            frames = [np.ascontiguousarray(f[:, ::-1]) for f in frames]
        encode_mp4(frames, 15.0, root / "rbm" / f"videos/{name}.mp4")
        rows.append(
            dict(
                id=name,
                task="stack the cups" if lost else parent.task,
                data_source="other_lab" if lost else "mw",
                file_name=f"videos/{name}.mp4",
                quality_label="successful",
                partial_success="1.0",
                is_robot="true",
            )
        )
    write_metadata(root / "rbm" / "metadata.parquet", rows)
    samples = root / "samples"
    result = runner.invoke(
        app,
        [
            "label",
            str(demo.dataset),
            "--out",
            str(samples),
            "--robometer",
            str(root / "rbm"),
            "--source-map",
            f"mw={SOURCE}",
            "--source-map",
            "other_lab=other_lab_robot",
        ],
    )
    assert result.exit_code == 0, result.output
    return samples, root / "rbm", parent.parent_id


def corpus_rows(samples: Path, trajectory: str) -> tuple[dict, pl.DataFrame]:
    """A corpus video's match record and its window samples (with their frames)."""
    [match] = (
        pl.read_parquet(samples / "matches.parquet")
        .filter(pl.col("trajectory_id") == trajectory)
        .to_dicts()
    )
    windows = pl.read_parquet(samples / "*" / "samples-*.parquet").filter(
        (pl.col("trajectory_id") == f"robometer:{trajectory}") & (pl.col("sample_kind") == "window")
    )
    return match, windows


def check_frames(rec: Recording, trajectory: str, times: list[int], windows: pl.DataFrame):
    """The video's frames are in the recording at ``times`` (frame i at times[i]; frames at
    one time in their order), byte for byte the frames its window samples embed."""
    order = np.argsort(times, kind="stable")
    shown, blobs = rec.series(f"/corpus/{trajectory}/video", "EncodedImage:blob")
    _, index = rec.series(f"/corpus/{trajectory}/frame", "Scalars:scalars")
    assert len(blobs) == len(times) and shown == [times[i] for i in order]
    assert index == order.astype(float).tolist()
    frame = {int(i): bytes(b) for i, b in zip(index, blobs, strict=True)}
    embedded = [
        (f, b)
        for fs, bs in windows.select("window_frames", "frames").iter_rows()
        for f, b in zip(fs, bs, strict=True)
    ]
    assert len(embedded) >= len(times) and all(frame[f] == b for f, b in embedded)


def test_corpus_videos_sit_beside_their_parents_camera_at_the_parent_times_they_matched(
    demo, corpus, tmp_path
):
    samples, _, parent = corpus
    rec = record(tmp_path, samples, parent)
    steps = steps_of(demo.dataset).filter(pl.col("parent_id") == parent)
    start = episodes_of(demo.dataset).filter(pl.col("parent_id") == parent)["start_ns"][0]
    stamp = {s: t - start for s, t in steps.select("step", "timestamp_ns").iter_rows()}
    camera, _ = rec.series("/camera/corner", "EncodedImage:blob")
    matched = pl.read_parquet(samples / "matches.parquet").filter(
        pl.col("accepted") & (pl.col("parent_id") == parent)
    )
    assert matched["trajectory_id"].to_list() == list(MARKS)
    for trajectory, marks in MARKS.items():
        match, windows = corpus_rows(samples, trajectory)
        # every frame at the parent time of the step it was matched to, beside that step's frame
        times = [stamp[s] for s in match["frame_steps"]]
        assert len(times) == match["num_frames"]
        check_frames(rec, trajectory, times, windows)
        assert set(times) <= set(camera)
        shown, confidence = rec.series(
            f"/corpus/{trajectory}/match/frame_confidence", "Scalars:scalars"
        )
        order = np.argsort(times, kind="stable")
        assert shown == sorted(times)
        assert confidence == [match["frame_confidence"][i] for i in order]
        # the match's confidence and marks, as the record holds them
        values = rec.static[f"/corpus/{trajectory}/match"]
        assert values["confidence"] == [match["confidence"]] and values["accepted"] == [True]
        assert values["monotone"] == [match["monotone"]]
        assert values["mirrored"] == [match["mirrored"]]
        from_record = [
            code
            for code, marked in (
                ("video_rewound", not match["monotone"]),
                ("instruction_mismatch", match["task_match"] == "mismatch"),
                ("video_mirrored", match["mirrored"]),
            )
            if marked
        ]
        assert values["marks"] == (from_record or ["none"]) == [marks or "none"]
        assert values["num_frames"] == [match["num_frames"]] == values["frames_shown"]
        # the video's progress labels at its windows, and why each loss is masked there
        labelled = windows.filter(pl.col("progress_target").is_not_null())
        shown, progress = rec.series(f"/corpus/{trajectory}/labels/progress", "Scalars:scalars")
        expected = zip(
            (labelled["timestamp_ns"] - start).to_list(),
            labelled["progress_target"].cast(pl.Float64).to_list(),
            strict=True,
        )
        assert sorted(zip(shown, progress, strict=True)) == sorted(expected) and progress
        lanes = []
        for loss in LOSSES:
            _, lane = rec.series(f"/corpus/{trajectory}/why/{loss}", "StateChange:state")
            masks = windows.select(f"mask_{loss}", f"reason_{loss}").iter_rows()
            assert sorted(lane[:-1]) == sorted(mask_state(m, r) for m, r in masks)
            lanes += lane
        assert any(marks in state for state in lanes) if marks else "video_" not in str(lanes)
        line = f"corpus video {trajectory}: accepted, confidence {match['confidence']:.3f}"
        assert f"{line}, {marks or 'no marks'}; {len(times)} frames" in rec.output
    # the parent's own lanes hold its own windows only; the videos' are theirs
    assert not [e for e in rec.rows if e.startswith("/why/video")]
    own = pl.read_parquet(samples / "*" / "samples-*.parquet").filter(
        (pl.col("trajectory_id") == parent) & (pl.col("sample_kind") == "window")
    )
    assert len(rec.series("/why/corner/progress", "StateChange:state")[0]) == own.height + 1
    # the default layout: the videos beside the camera they were matched to, in one row
    parts = rec.layout()
    origin = {
        k: v["ViewBlueprint:space_origin"][0]
        for k, v in parts.items()
        if "ViewBlueprint:space_origin" in v
    }
    [view] = [k for k, o in origin.items() if o == "/camera/corner"]
    [row] = [p for p in parts.values() if view in (p.get("ContainerBlueprint:contents") or [])]
    assert row["ContainerBlueprint:container_kind"] == [2]  # horizontal
    assert [origin[c] for c in row["ContainerBlueprint:contents"]] == [
        "/camera/corner",
        *(f"/corpus/{t}/video" for t in MARKS),
    ]


def test_a_corpus_video_without_a_parent_is_viewed_by_its_id_on_its_own_clock(corpus, tmp_path):
    samples, _, parent = corpus
    rec = record(tmp_path, samples, LOST[1])  # either id names the near-duplicate group
    assert rec.output.startswith(f"robometer:{LOST[0]}: 2 corpus videos without a parent")
    assert rec.timelines == {TIMELINE}
    for trajectory in LOST:
        match, windows = corpus_rows(samples, trajectory)
        assert not match["accepted"] and match["frame_steps"] is None
        # its frames on its own clock: where the label stage put its windows, 0 at its start
        times = dict(windows.select("anchor_frame", "timestamp_ns").iter_rows())
        assert sorted(times) == list(range(match["num_frames"])) and times[0] == 0
        check_frames(rec, trajectory, [times[i] for i in range(match["num_frames"])], windows)
        values = rec.static[f"/corpus/{trajectory}/match"]
        assert values["reason"] == [match["reason"]] == ["no_candidate_parent"]
        assert values["accepted"] == [False] and values["marks"] == ["none"]
        assert "confidence" not in values and match["confidence"] is None
        assert values.get("duplicate_of") == ([LOST[0]] if trajectory == LOST[1] else None)
        _, lane = rec.series(f"/corpus/{trajectory}/why/dynamics", "StateChange:state")
        assert set(lane[:-1]) == {"masked: parent_unmatched"}
    assert f"robometer:{LOST[0]}" in rec.static["/episode"]["TextDocument:text"][0]
    again = record(tmp_path, samples, f"robometer:{LOST[0]}")
    assert again.output == rec.output
    # a video with a parent is shown with it, and the id says which
    out = str(tmp_path / "x.rrd")
    result = runner.invoke(app, ["view", str(samples), "-e", "rewound", "-o", out])
    assert result.exit_code == 2 and f"--episode {parent}" in " ".join(result.output.split())


def test_a_moved_corpus_leaves_its_frames_out_until_robometer_names_it(corpus, tmp_path):
    samples, root, parent = corpus
    moved = root.with_name("moved")
    root.rename(moved)
    try:
        rec = record(tmp_path, samples, parent)
        found = record(tmp_path, samples, parent, "--robometer", str(moved))
    finally:
        moved.rename(root)
    for trajectory in MARKS:
        match, _ = corpus_rows(samples, trajectory)
        assert not rec.rows[f"/corpus/{trajectory}/video"]
        assert rec.static[f"/corpus/{trajectory}/match"]["frames_shown"] == [0]
        path = f"/corpus/{trajectory}/match/frame_confidence"
        _, confidence = rec.series(path, "Scalars:scalars")
        assert len(confidence) == match["num_frames"]  # the match is the record's, frames or not
        _, lines = rec.series(f"/corpus/{trajectory}/events", "TextLog:text")
        assert any("frames not shown" in line and "--robometer" in line for line in lines)
        assert len(found.rows[f"/corpus/{trajectory}/video"]) == match["num_frames"]
    assert "frames not shown: plain" in " ".join(rec.output.split())


# -- the report -----------------------------------------------------------------------------


class Page(HTMLParser):
    """The tables (by id: rows of cell texts, header first), links and code of a page."""

    def __init__(self, text: str):
        super().__init__()
        self.tables: dict[str, list[list[str]]] = {}
        self.links: list[str] = []
        self.codes: list[str] = []
        self._table = self._cell = self._code = None
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "table":
            self._table = self.tables.setdefault(attrs.get("id", ""), [])
        elif tag == "tr" and self._table is not None:
            self._table.append([])
        elif tag in ("td", "th") and self._table is not None:
            self._cell = []
        elif tag == "code":
            self._code = []
        for key in ("href", "src"):
            if attrs.get(key) and not attrs[key].startswith("#"):
                self.links.append(attrs[key])

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self._table[-1].append(" ".join("".join(self._cell).split()))
            self._cell = None
        elif tag == "table":
            self._table = None
        elif tag == "code" and self._code is not None:
            self.codes.append("".join(self._code))
            self._code = None

    def handle_data(self, data):
        for text in (self._cell, self._code):
            if text is not None:
                text.append(data)


def chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        if found := shutil.which(name):
            return found
    raise AssertionError("no Chromium: scripts/system-deps.sh installs it (make test runs it)")


def screenshot(page: Path, out: Path) -> np.ndarray:
    """The page as headless Chromium renders it, 1280 px wide, read back as BGR pixels."""
    done = subprocess.run(
        [
            chromium(),
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--hide-scrollbars",
            "--window-size=1280,2000",
            f"--screenshot={out}",
            page.resolve().as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert done.returncode == 0 and out.is_file(), done.stderr
    image = cv2.imread(str(out))
    assert image is not None and image.shape[:2] == (2000, 1280)
    return image


def report(directory: Path, out: Path) -> None:
    result = runner.invoke(app, ["report", str(directory), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert f"report: {out / 'index.html'}" in result.output


def test_the_report_renders_in_chromium_with_the_numbers_of_fierce_masks_and_the_audit(
    demo, tmp_path, monkeypatch
):
    out = tmp_path / "report"
    report(demo.samples, out)
    image = screenshot(out / "index.html", tmp_path / "shot.png")
    colours = np.unique(image.reshape(-1, 3), axis=0)
    assert len(colours) > 100 and image.std() > 10  # text, tables, plots, frames: not blank
    index = Page((out / "index.html").read_text())
    pages = [out / "index.html", *sorted((out / "episodes").glob("*.html"))]
    for page in pages:  # every link leads to a file beside the page
        for link in Page(page.read_text()).links:
            assert (page.parent / link).is_file(), f"{page.name}: {link}"
    assert any(link.startswith("images/audit-") for link in index.links)
    assert sum(link.startswith("episodes/") for link in index.links) >= 3

    audit = json.loads((demo.dataset / "audit" / "report.json").read_text())
    severity = {row[0]: int(row[1]) for row in index.tables["audit-severity"][1:]}
    assert severity == {
        s: audit["severity_counts"].get(s, 0) for s in ("severe", "warning", "info")
    }
    [(source, info)] = audit["sources"].items()
    table = {row[0]: int(row[1]) for row in index.tables[f"audit-{source}"][1:]}
    assert table == info["findings"]
    groups = index.tables[f"findings-{source}"]
    assert sum(int(row[3]) for row in groups[1:]) == sum(info["findings"].values())

    rates = [row for row in index.tables[f"mask-rates-{source}"][1:]]
    expected = [
        [r["split"], r["sample_kind"], str(r["samples"]), *(f"{r[x]:.3f}" for x in LOSSES)]
        for r in mask_table(demo.samples).iter_rows(named=True)
    ]
    assert rates == expected
    header, *reasons = index.tables[f"mask-reasons-{source}"]
    splits = header[2:-1]
    shown = {
        (r[0], r[1], s): int(c) for r in reasons for s, c in zip(splits, r[2:-1], strict=True) if c
    }
    counted = {
        (r["loss"], r["reason"], r["split"]): r["samples"]
        for r in reason_counts(demo.samples).iter_rows(named=True)
    }
    assert shown == counted and ("failure", "policy_round_mismatch", "train") in shown

    counts = index.tables["counts"]
    episodes = pl.read_parquet(demo.dataset / "*" / "episodes.parquet")
    assert sum(int(row[2]) for row in counts[1:]) == episodes.height
    assert sum(int(row[-1]) for row in counts[1:]) == mask_table(demo.samples)["samples"].sum()

    # an example page: its strip of frames, and the command that opens it, which runs
    first = sorted((out / "episodes").glob("*.html"))[0]
    example = Page(first.read_text())
    assert sum(link.endswith(".jpg") for link in example.links) == 6
    [command] = [c for c in example.codes if c.startswith("fierce view ")]
    words = shlex.split(command)
    monkeypatch.chdir(tmp_path)  # its --out names a file in the working directory
    result = runner.invoke(app, words[1:])
    assert result.exit_code == 0, result.output
    assert (tmp_path / words[-1]).stat().st_size > 10_000 and words[-1].endswith(".rrd")


def test_the_report_lists_the_quarantine_and_links_a_severe_finding_to_its_episode(
    frozen, tmp_path
):
    dataset, samples = frozen
    out = tmp_path / "report"
    report(samples, out)
    index = Page((out / "index.html").read_text())
    [header, row] = index.tables["quarantine"]
    assert row[0].endswith(f"{BROKEN}.bag") and row[1] == "*" and "not a readable" in row[-1]
    [severe] = [r for r in index.tables["findings-example_reaching"] if r[0] == "severe"]
    assert severe[1:3] == ["frozen_stream", "camera_front"] and severe[3] == "1"
    parent = pl.read_parquet(dataset / "audit" / "findings.parquet").filter(
        pl.col("severity") == "severe"
    )["parent_id"][0]
    assert parent.split(":")[1] in severe[-1]  # the example episode, by its log name
    reasons = index.tables["mask-reasons-example_reaching"]
    assert any(r[1] == "observation_corrupt" for r in reasons)
    page = Page(next((out / "episodes").glob("*frozen*.html")).read_text())
    [finding] = [r for r in page.tables["episode-findings"][1:] if r[0] == "severe"]
    assert finding[:3] == ["severe", "frozen_stream", "camera_front"]
    assert re.fullmatch(r"\d\.\d\d – \d\.\d\d s", finding[3])


def test_a_report_rewrites_its_own_directory_and_refuses_any_other(demo, frozen, tmp_path):
    out = tmp_path / "report"
    report(demo.samples, out)
    before = set(json.loads((out / "report.json").read_text())["files"])
    report(frozen[1], out)  # another directory's report replaces the first's files
    after = set(json.loads((out / "report.json").read_text())["files"])
    on_disk = {str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()}
    assert on_disk == after | {"report.json"} and before - after
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    result = runner.invoke(app, ["report", str(demo.dataset), "--out", str(tmp_path / "mine")])
    assert result.exit_code == 2 and "not a fierce report" in result.output
    assert [p.name for p in (tmp_path / "mine").iterdir()] == ["notes.txt"]


def test_a_dataset_alone_reports_without_masks_and_views_without_samples(demo, tmp_path):
    out = tmp_path / "report"
    report(demo.dataset, out)
    text = (out / "index.html").read_text()
    assert "A dataset without samples" in text and "mask-rates" not in text
    rec = record(tmp_path, demo.dataset, demo_parent(demo))
    assert not [e for e in rec.rows if e.startswith("/why/")]
    assert "No samples" in rec.static["/episode"]["TextDocument:text"][0]


def test_a_reward_table_shows_each_transitions_reward_terms_and_exclusion(scored_sample, tmp_path):
    samples, snapshot, _ = scored_sample
    rewards = tmp_path / "rewards"
    done = runner.invoke(app, ["rl", "relabel", str(snapshot), str(samples), "--out", str(rewards)])
    assert done.exit_code == 0, done.output
    table = pl.read_parquet(rewards / "*" / "rewards-*.parquet")
    parent = table.filter(pl.col("excluded").is_not_null())["parent_id"].sort()[0]
    rows = table.filter(pl.col("parent_id") == parent).sort("timestamp_ns")
    rec = record(tmp_path, rewards, parent)
    start = pl.read_parquet(samples / "*" / "samples-*.parquet").filter(
        pl.col("parent_id") == parent
    )["episode_start_ns"][0]
    for name in ("reward", "outcome_term", "time_term", "risk_term", "potential_term"):
        kept = rows.filter(pl.col(name).is_not_null())
        times, values = rec.series(f"/rewards/corner/{name}", "Scalars:scalars")
        assert times == (kept["timestamp_ns"] - start).to_list()
        assert np.array_equal(floats(values), kept[name].cast(pl.Float64).to_numpy())
    excluded = rows.filter(pl.col("excluded").is_not_null())
    times, lines = rec.series("/rewards/corner/excluded", "TextLog:text")
    assert times == (excluded["timestamp_ns"] - start).to_list()
    assert lines == [f"transition excluded from the update: {r}" for r in excluded["excluded"]]
    assert rec.rows["/why/corner/failure"]  # read with the samples it was computed from
