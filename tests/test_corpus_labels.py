"""Robometer videos in the label stage: a corpus made from the bundled sample's own parents
(so the parent and the step of every frame are known), plus videos that have no parent here,
labelled together with the sample."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import polars as pl
import pytest

from fierce_data.label.corpus import CORPUS_VIEW, ID_PREFIX, match_for_labels
from fierce_data.label.rules import ACTION_LOSSES
from fierce_data.label.run import MATCHES, label_dataset

from .robometer_corpus import corpus_frames, encode_mp4, parent_videos, retime, write_metadata

SOURCE = "metaworld_peg_insert_side"
FPS = 15.0
MATCHED = 6  # the first parents get a corpus video each
MARKED = ("rewound", "other_task", "mirrored")  # matched too, with a mark
# (quality_label, partial_success) of the matched videos, as RBM-1M spells them
LABELS = [("success", "1.0"), ("successful", "1"), ("failure", "0"), ("suboptimal", "0.4")] + [
    ("successful", "1.0")
] * 2


@pytest.fixture(scope="module")
def dataset(audited_sample) -> Path:
    return audited_sample  # shared, read only: tests that change it work on a copy


@pytest.fixture(scope="module")
def corpus(dataset, tmp_path_factory):
    """Matched videos of the first parents, three matched videos with a mark, and two copies
    of a video of a data source mapped to a source that is not in the dataset."""
    root = tmp_path_factory.mktemp("corpus-labels") / "rbm"
    videos = parent_videos(dataset, "corner")
    parents = [videos[k] for k in sorted(videos) if len(videos[k].frames) >= 40]  # whole rollouts
    rows, truth = [], {}
    for number, parent in enumerate(parents[:MATCHED]):
        shown = retime(len(parent.frames), 10.0, FPS)
        frames = corpus_frames(parent, shown, keep=0.9)
        name = f"videos/m{number}.mp4"
        encode_mp4(frames, FPS, root / name)
        quality, partial = LABELS[number]
        rows.append(
            dict(
                id=f"m{number}",
                task=parent.task,
                data_source="mw",
                file_name=name,
                quality_label=quality,
                partial_success=partial,
                is_robot="true",
            )
        )
        truth[f"m{number}"] = (parent.parent_id, shown, frames)
    # matched with a mark: played forward then back, labelled with a foreign instruction,
    # mirrored; each keeps its parent and loses what the mark makes wrong
    marked = {
        "rewound": (parents[1], np.concatenate([shown := retime(40, 10.0, FPS), shown[-2::-1]])),
        "other_task": (parents[2], retime(len(parents[2].frames), 10.0, FPS)),
        "mirrored": (parents[-1], np.arange(40)),
    }
    for name, (parent, steps) in marked.items():
        frames = corpus_frames(parent, steps, keep=0.9)
        if name == "mirrored":
            frames = [np.ascontiguousarray(f[:, ::-1]) for f in frames]
        encode_mp4(frames, FPS, root / f"videos/{name}.mp4")
        rows.append(
            dict(
                id=name,
                task="fold the towel in half" if name == "other_task" else parent.task,
                data_source="mw",
                file_name=f"videos/{name}.mp4",
                quality_label="successful",
                partial_success="1.0",
                is_robot="true",
            )
        )
        truth[name] = (parent.parent_id, steps, frames)
    # two re-encodes of one execution of a source that has no parents here: one group
    for name, keep in (("elsewhere", 0.9), ("elsewhere_copy", 0.95)):
        frames = corpus_frames(parents[0], np.arange(30), keep=keep)
        encode_mp4(frames, FPS, root / f"videos/{name}.mp4")
        rows.append(
            dict(
                id=name,
                task="stack the cups",
                data_source="other_lab",
                file_name=f"videos/{name}.mp4",
                quality_label="successful",
                partial_success="1.0",
                is_robot="true",
            )
        )
    rows.append(
        dict(
            id="gone",
            task=parents[0].task,
            data_source="mw",
            file_name="videos/missing.mp4",
            quality_label="successful",
            partial_success="1.0",
            is_robot="true",
        )
    )  # no such video: an error record, the rest is labelled
    write_metadata(root / "metadata.parquet", rows)
    return root, truth


@pytest.fixture(scope="module")
def labelled(dataset, corpus, tmp_path_factory):
    root, _ = corpus
    matched = match_for_labels(root, dataset, {"mw": SOURCE, "other_lab": "other_lab_robot"})
    out = tmp_path_factory.mktemp("corpus-labels") / "samples"
    label_dataset(dataset, out, corpus=matched)
    samples = pl.read_parquet(out / "*" / "samples-*.parquet")
    return out, matched, samples


def _of(samples: pl.DataFrame, trajectory: str) -> pl.DataFrame:
    return samples.filter(pl.col("trajectory_id") == ID_PREFIX + trajectory)


def test_matched_videos_join_their_parent(labelled, corpus, dataset):
    out, matched, samples = labelled
    _, truth = corpus
    by_id = {r.trajectory_id: r for r in matched.records}
    episodes = pl.read_parquet(dataset / "*" / "episodes.parquet")
    for trajectory, (parent_id, shown, _) in truth.items():
        if trajectory in MARKED:
            continue  # test_marked_matches_...
        assert by_id[trajectory].accepted and by_id[trajectory].parent_id == parent_id
        mine = _of(samples, trajectory)
        split = episodes.filter(pl.col("parent_id") == parent_id)["split"][0]
        assert set(mine["parent_id"]) == {parent_id} and set(mine["split"]) == {split}
        assert set(mine["view"]) == {CORPUS_VIEW} and set(mine["source"]) == {SOURCE}
        assert (mine["match_confidence"] >= 0.7).all()
        windows = mine.filter(pl.col("sample_kind") == "window")
        # every frame at a decision of the parent is an anchor, its step the one it shows
        decisions = set(
            samples.filter(
                (pl.col("trajectory_id") == parent_id) & (pl.col("sample_kind") == "window")
            )["anchor_step"]
        )
        windows = windows.sort("anchor_frame")
        assert set(windows["anchor_step"]) <= decisions
        assert len(windows) >= 0.9 * len(shown)
        error = np.abs(windows["anchor_step"].to_numpy() - shown[windows["anchor_frame"]])
        assert error.mean() <= 0.3, (trajectory, error)


def test_matched_windows_carry_the_parents_chunk_and_their_own_future_frame(labelled, corpus):
    out, _, samples = labelled
    parents = samples.filter(
        (pl.col("sample_kind") == "window") & ~pl.col("trajectory_id").str.starts_with(ID_PREFIX)
    )
    chunks = {
        (r["parent_id"], r["anchor_step"]): r["chunk"]
        for r in parents.select("parent_id", "anchor_step", "chunk").iter_rows(named=True)
    }
    checked = 0
    for trajectory, (parent_id, shown, frames) in corpus[1].items():
        if trajectory in MARKED:
            continue
        windows = _of(samples, trajectory).filter(pl.col("sample_kind") == "window")
        for row in windows.iter_rows(named=True):
            if row["chunk"] is not None and (parent_id, row["anchor_step"]) in chunks:
                assert row["chunk"] == chunks[(parent_id, row["anchor_step"])]
                checked += 1
            for loss in ("failure", "ranking"):
                assert row[f"mask_{loss}"] == 0
                assert "counted_on_parent" in row[f"reason_{loss}"].split(";")
            if row["mask_dynamics"]:
                # the future frame is the corpus frame that shows step t+H, not a parent view
                frame = np.flatnonzero(shown == row["future_step"])[0]
                decoded = cv2.imdecode(np.frombuffer(row["future_frame"], np.uint8), 1)
                error = np.abs(decoded[..., ::-1].astype(int) - frames[frame].astype(int)).mean()
                assert error < 6
        assert windows["mask_dynamics"].sum() > 0
    assert checked > 50


def test_videos_without_a_parent_supervise_progress_and_preference_only(labelled):
    out, matched, samples = labelled
    by_id = {r.trajectory_id: r for r in matched.records}
    assert by_id["elsewhere"].reason == by_id["elsewhere_copy"].reason == "no_candidate_parent"
    # the two copies are one group: one parent id, one split
    assert by_id["elsewhere_copy"].duplicate_of == "elsewhere"
    both = pl.concat([_of(samples, "elsewhere"), _of(samples, "elsewhere_copy")])
    assert set(both["parent_id"]) == {ID_PREFIX + "elsewhere"} and both["split"].n_unique() == 1
    for trajectory in ("elsewhere", "elsewhere_copy"):
        mine = _of(samples, trajectory)
        assert mine["anchor_step"].is_null().all() and mine["chunk"].is_null().all()
        # no parent steps: neither proprio states nor past commands are known
        assert mine["window_states"].is_null().all() and mine["past_commands"].is_null().all()
        windows = mine.filter(pl.col("sample_kind") == "window")
        assert len(windows) > 0 and (windows["mask_progress"] == 1).all()
        for loss in ACTION_LOSSES:
            assert (windows[f"mask_{loss}"] == 0).all()
            assert set(windows[f"reason_{loss}"]) == {"parent_unmatched"}
        assert set(mine["source"]) == {"other_lab_robot"}


def _reasons(rows: pl.DataFrame, loss: str) -> set[str]:
    return {code for r in rows[f"reason_{loss}"].drop_nulls() for code in r.split(";")}


def test_marked_matches_join_their_parent_and_lose_what_the_mark_makes_wrong(
    labelled, corpus, dataset
):
    out, matched, samples = labelled
    _, truth = corpus
    by_id = {r.trajectory_id: r for r in matched.records}
    episodes = pl.read_parquet(dataset / "*" / "episodes.parquet")
    for name in MARKED:
        parent_id = truth[name][0]
        assert by_id[name].accepted and by_id[name].parent_id == parent_id, by_id[name]
        mine = _of(samples, name)
        split = episodes.filter(pl.col("parent_id") == parent_id)["split"][0]
        assert set(mine["parent_id"]) == {parent_id} and set(mine["split"]) == {split}
    assert not by_id["rewound"].monotone and by_id["mirrored"].mirrored
    assert by_id["other_task"].task_match == "mismatch"
    # the clean twins carry no mark
    clean = samples.filter(pl.col("trajectory_id").str.contains(f"^{ID_PREFIX}m[0-9]$"))
    for loss in ("progress", "preference", "dynamics"):
        assert not _reasons(clean, loss) & {
            "video_rewound",
            "instruction_mismatch",
            "video_mirrored",
        }
    # another instruction: no progress or preference from the corpus label; dynamics kept
    other = _of(samples, "other_task")
    for loss in ("progress", "preference"):
        assert (other[f"mask_{loss}"] == 0).all() and "instruction_mismatch" in _reasons(
            other, loss
        )
    assert other["mask_dynamics"].sum() > 0
    # mirrored: the parent's commands are not its actions; progress kept
    mirrored = _of(samples, "mirrored").filter(pl.col("sample_kind") == "window")
    assert (mirrored["mask_dynamics"] == 0).all()
    assert "video_mirrored" in _reasons(mirrored, "dynamics")
    assert mirrored["mask_progress"].sum() > 0
    # rewound: windows whose frames run backward supervise nothing, forward ones keep their
    # labels with the progress of the step they show; the whole is no preference unit
    rewound = _of(samples, "rewound")
    shown = truth["rewound"][1]
    parent_steps = episodes.filter(pl.col("parent_id") == truth["rewound"][0])["num_steps"][0]
    windows = rewound.filter(pl.col("sample_kind") == "window")
    mapped = by_id["rewound"].frame_steps  # the steps the matcher says each frame shows
    backward = forward = disagree = 0
    for row in windows.iter_rows(named=True):
        span = slice(min(row["window_frames"]), max(row["window_frames"]) + 1)
        runs_forward = bool(np.all(np.diff(mapped[span]) >= 0))
        disagree += runs_forward != bool(np.all(np.diff(shown[span]) >= 0))  # vs the truth
        if runs_forward:
            forward += 1
            assert "video_rewound" not in (row["reason_progress"] or "")
            if row["mask_progress"]:
                assert row["progress_target"] == pytest.approx(
                    row["anchor_step"] / (parent_steps - 1), abs=1e-6
                )
        else:
            backward += 1
            for loss in ("progress", "preference", "dynamics", "failure", "ranking"):
                assert row[f"mask_{loss}"] == 0 and "video_rewound" in row[f"reason_{loss}"]
    assert forward >= 10 and backward >= 10 and disagree <= 0.1 * len(windows)
    assert windows.filter(pl.col("mask_progress") == 1).height >= 10
    whole = rewound.filter(pl.col("sample_kind") == "trajectory")
    assert "video_rewound" in _reasons(whole, "preference")
    pairs = pl.read_parquet(out / "preferences.parquet")
    ids = set(pairs["chosen_sample_id"]) | set(pairs["rejected_sample_id"])
    assert not {i for i in ids if i.startswith((ID_PREFIX + "rewound", ID_PREFIX + "other"))}


def test_corpus_labels_set_progress_and_preference(labelled):
    out, _, samples = labelled
    failed = _of(samples, "m2")  # quality "failure", partial success 0
    trajectory = failed.filter(pl.col("sample_kind") == "trajectory").row(0, named=True)
    assert trajectory["progress_target"] == 0.0  # the one known value: its last frame
    partial = _of(samples, "m3").filter(pl.col("sample_kind") == "window")
    assert set(partial["reason_progress"].drop_nulls()) == {"partial_success_not_final"}
    good = _of(samples, "m0").filter(pl.col("sample_kind") == "window").sort("anchor_frame")
    whole = _of(samples, "m0").filter(pl.col("sample_kind") == "trajectory")
    frames = whole["window_frames"][0][-1] + 1  # the whole-trajectory sample ends on the last
    expected = good["anchor_frame"].to_numpy() / (frames - 1)  # first-frame relative
    assert np.allclose(good["progress_target"].to_numpy(), expected, atol=1e-6)
    pairs = pl.read_parquet(out / "preferences.parquet")
    mine = pairs.filter(pl.col("chosen_sample_id").str.starts_with(ID_PREFIX))
    assert {"rewound", "reversed"} <= set(mine["pair_kind"])
    split_of = dict(samples.select("sample_id", "split").iter_rows())
    for row in pairs.iter_rows(named=True):
        assert split_of[row["chosen_sample_id"]] == split_of[row["rejected_sample_id"]]


def test_no_parent_crosses_splits_and_the_record_is_kept(labelled):
    out, matched, samples = labelled
    per_parent = samples.group_by("parent_id").agg(pl.col("split").n_unique().alias("n"))
    assert (per_parent["n"] == 1).all()
    table = pl.read_parquet(out / MATCHES)
    videos = MATCHED + len(MARKED) + 2  # and the two videos of another lab
    assert table.height == len(matched.records) == videos
    manifest = json.loads((out / "manifest.json").read_text())
    summary = manifest["corpus"]["matching"]
    assert summary["accepted"] == MATCHED + len(MARKED) and summary["trajectories"] == videos
    [error] = manifest["corpus"]["errors"]
    assert (error["episode_key"], error["field"]) == ("gone", "file_name")
    normalized = {(n["field"], n["raw"]) for n in manifest["corpus"]["normalizations"]}
    assert ("quality_label", "success") in normalized


def test_the_cli_labels_with_a_corpus_and_prints_the_matches(dataset, corpus, tmp_path):
    from typer.testing import CliRunner

    from cli.main import app

    root, _ = corpus
    out = tmp_path / "samples"
    result = CliRunner().invoke(
        app,
        [
            "label",
            str(dataset),
            "--out",
            str(out),
            "--robometer",
            str(root),
            "--source-map",
            f"mw={SOURCE}",
            "--workers",
            "2",
            "--parent-index",
            str(tmp_path / "index"),
        ],
    )
    assert result.exit_code == 0, result.output
    assert "parent matches" in result.output and "unmapped data sources" in result.output
    # unmapped here, the other lab's videos are searched in every source and their frames
    # find the parent they were cut from, whatever their instruction says
    assert "11 (100.0%)" in result.output
    assert "not read:" in result.output and "missing.mp4: gone: file_name: video file" in (
        " ".join(result.output.split())
    )
    assert "instruction_mismatch" in result.output  # the mask table's reasons
    table = pl.read_parquet(out / MATCHES)
    assert table.filter(pl.col("trajectory_id") == "elsewhere")["source_mapping"][0] == (
        "unmapped_all_sources"
    )
    manifest = tmp_path / "index" / "manifest.json"
    assert manifest.exists()  # built, written, and reused (not rehashed) by a rerun:
    written = manifest.stat().st_mtime_ns
    again = CliRunner().invoke(
        app,
        [
            "label",
            str(dataset),
            "--out",
            str(tmp_path / "again"),
            "--robometer",
            str(root),
            "--source-map",
            f"mw={SOURCE}",
            "--parent-index",
            str(tmp_path / "index"),
        ],
    )
    assert again.exit_code == 0, again.output
    assert pl.read_parquet(tmp_path / "again" / MATCHES).equals(table)
    assert manifest.stat().st_mtime_ns == written
    bad = CliRunner().invoke(
        app, ["label", str(dataset), "--out", str(tmp_path / "x"), "--robometer", str(tmp_path)]
    )
    assert bad.exit_code != 0 and "not a Robometer corpus" in " ".join(bad.output.split())
