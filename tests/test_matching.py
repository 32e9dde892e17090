"""Parent matching on ground truth: corpus videos made from real parent frames (the bundled
MetaWorld sample and the Bridge fixture), cropped, resized, re-timed or subsampled and
re-encoded with H.264, read back through the Robometer reader, matched against the restored
datasets. The parent and the step each corpus frame shows are known."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest

from fierce_data.ingest.robometer import open_robometer
from fierce_data.match.alignment import MatchSettings
from fierce_data.match.candidates import candidates
from fierce_data.match.corpus import match_corpus
from fierce_data.match.disk_index import DiskParentIndex, ParentIndexError
from fierce_data.match.fingerprint import fingerprints, hamming, phash
from fierce_data.match.index import ParentIndex
from fierce_data.match.matcher import REASONS, match_frames
from fierce_data.match.table import match_summary, match_table
from fierce_data.restore.run import restore
from fierce_data.source_config import load_config

from .conftest import BRIDGE, ROOT
from .robometer_corpus import (
    Variant,
    ground_truth_corpus,
    match_accuracy,
    parent_videos,
)

SAMPLE_SOURCE = "metaworld_peg_insert_side"
SAMPLE_VARIANTS = [
    Variant("retimed-15fps-crop90", 15.0, "retime", 0.90),
    Variant("subsampled-32-crop88-112px", 10.0, 32, 0.88, (112, 112)),
]


@pytest.fixture(scope="module")
def sample_index(restored_sample):
    return ParentIndex.build([restored_sample])


@pytest.fixture(scope="module")
def sample_corpus(tmp_path_factory, sample_parents):
    root = tmp_path_factory.mktemp("rbm-sample")
    return ground_truth_corpus(root, sample_parents, SAMPLE_VARIANTS, 10.0, "metaworld_sim")


@pytest.fixture(scope="module")
def sample_matches(sample_corpus, sample_index):
    root, _ = sample_corpus
    corpus = open_robometer(root)
    records, errors = match_corpus(corpus, sample_index, {"metaworld_sim": SAMPLE_SOURCE})
    assert errors == [] and corpus.errors == []
    return records


def test_sample_videos_find_their_parent_and_frames(sample_matches, sample_corpus, sample_parents):
    parents = sample_parents
    _, truth = sample_corpus
    assert len(sample_matches) == len(truth) == len(SAMPLE_VARIANTS) * len(parents)
    for variant in SAMPLE_VARIANTS:
        mine = [r for r in sample_matches if r.trajectory_id.startswith(variant.name)]
        accuracy = match_accuracy(mine, truth)
        assert accuracy["parent_accuracy"] == 1.0, (variant.name, accuracy)
        assert accuracy["frame_exact"] >= 0.9, (variant.name, accuracy)
        assert accuracy["mean_step_error"] <= 0.2, (variant.name, accuracy)
    for record in sample_matches:
        assert record.reason == "accepted" and record.source == SAMPLE_SOURCE
        assert record.view == "corner" and record.task_match == "exact"
        assert record.confidence >= 0.75  # acceptance needs 0.7; the sample's least is 0.78
        assert record.runner_up_confidence is not None  # siblings share the scene
        assert record.confidence - record.runner_up_confidence >= 0.3
        assert np.all(np.diff(record.frame_steps) >= 0)  # monotonic
        assert record.monotone and not record.mirrored and record.duplicate_of is None
        assert record.frame_confidence.shape == record.frame_steps.shape
        parent_id, shown = truth[record.trajectory_id]
        fps = 15.0 if record.trajectory_id.startswith("retimed") else 10.0
        steps = len(next(p for p in parents if p.parent_id == parent_id).frames)
        expected = ((steps - 1) / 10.0) / ((len(shown) - 1) / fps)  # parent s per video s
        assert record.time_ratio == pytest.approx(expected, rel=0.1)


@pytest.mark.parametrize("engine", ["local", "ray"])
def test_worker_processes_give_the_same_records_in_corpus_order(
    sample_matches, sample_corpus, sample_index, engine, request
):
    root, _ = sample_corpus
    calls = []
    if engine == "ray":
        from fierce_data.engine.ray import RayEngine

        request.getfixturevalue("local_ray")
    records, errors = match_corpus(
        open_robometer(root),
        sample_index,
        {"metaworld_sim": SAMPLE_SOURCE},
        workers=2,
        batch=7,
        progress=lambda done, total: calls.append((done, total)),
        engine=RayEngine() if engine == "ray" else None,
    )
    assert errors == [] and calls[-1] == (len(sample_matches),) * 2
    assert [r.trajectory_id for r in records] == [r.trajectory_id for r in sample_matches]
    for a, b in zip(records, sample_matches, strict=True):
        assert (a.parent_id, a.reason, a.confidence) == (b.parent_id, b.reason, b.confidence)
        assert np.array_equal(a.frame_steps, b.frame_steps)


def _without_parent(corpus, trajectory, index, parent_id, source=("metaworld_sim", SAMPLE_SOURCE)):
    """The trajectory matched against the index with its parent left out."""
    frames, times = corpus.frames(trajectory)
    data_source, mapped = source
    return match_frames(
        trajectory.id,
        frames,
        times,
        index.drop([parent_id]),
        data_source=data_source,
        task=trajectory.task,
        source_map={data_source: mapped},
    )


def test_a_video_whose_parent_is_absent_is_rejected(sample_corpus, sample_index):
    root, truth = sample_corpus
    corpus = open_robometer(root)
    chosen = [t for t in corpus.trajectories if t.id.endswith(("-00", "-07", "-13", "-21"))]
    assert len(chosen) == 8
    for trajectory in chosen:
        parent_id, _ = truth[trajectory.id]
        assert parent_id not in sample_index.drop([parent_id]).parent_ids
        record = _without_parent(corpus, trajectory, sample_index, parent_id)
        assert not record.accepted, record
        assert record.reason in ("below_threshold", "ambiguous_runner_up")
        assert record.confidence < MatchSettings().min_confidence
        assert record.frame_steps is None and record.frame_confidence is None


# a corpus's defects, each with the mark an accepted record must carry; the clean twin has none
DEFECTS = {
    "rewound": (Variant("rewound", 15.0, "retime", 0.90, rewound=True), "monotone", False),
    "other-instruction": (
        Variant("other-instruction", 15.0, "retime", 0.90, wrong_task=True),
        "task_match",
        "mismatch",
    ),
    "mirrored": (Variant("mirrored", 15.0, "retime", 0.90, mirrored=True), "mirrored", True),
    "crop70": (Variant("crop70", 15.0, "retime", 0.70), "crop", None),
}
CLEAN = Variant("clean", 15.0, "retime", 0.90)
MARKS = {"monotone": True, "task_match": "exact", "mirrored": False}


@pytest.mark.parametrize("defect", sorted(DEFECTS))
def test_rewound_mismatched_mirrored_and_cropped_videos_find_their_parent(
    defect, tmp_path, sample_parents, sample_index
):
    variant, field, value = DEFECTS[defect]
    parents = sample_parents[3:6]
    root, truth = ground_truth_corpus(tmp_path, parents, [variant, CLEAN], 10.0, "metaworld_sim")
    corpus = open_robometer(root)
    records, _ = match_corpus(corpus, sample_index, {"metaworld_sim": SAMPLE_SOURCE})
    defective = [r for r in records if r.trajectory_id.startswith(variant.name)]
    clean = [r for r in records if r.trajectory_id.startswith("clean")]
    for group in (defective, clean):
        accuracy = match_accuracy(group, truth)
        assert accuracy["parent_accuracy"] == 1.0, (defect, group)
        assert accuracy["frame_exact"] >= 0.9 and accuracy["mean_step_error"] <= 0.2, accuracy
    for record in clean:  # the twin carries no mark
        assert all(getattr(record, k) == v for k, v in MARKS.items()), record
    for record in defective:
        if value is not None:
            assert getattr(record, field) == value, record
        else:  # the crop estimate finds the 70 % crop
            assert record.crop == pytest.approx(variant.keep, abs=0.04)
        if defect == "rewound":  # forward, then back: the map follows both ways
            assert record.frame_steps[-1] == truth[record.trajectory_id][1][-1] == 0
    # with its parent left out, a defective video is rejected (the fallbacks find no other)
    for trajectory in corpus.trajectories[:2]:
        alone = _without_parent(corpus, trajectory, sample_index, truth[trajectory.id][0])
        assert not alone.accepted, alone


def test_unmatched_near_duplicates_are_grouped(tmp_path, sample_parents, sample_index):
    """Two re-encodes (other crops and rates) of one execution whose parent is absent form
    one group; a third video of another execution stays alone."""
    copies = [Variant("a", 15.0, "retime", 0.90), Variant("b", 10.0, 32, 0.95, (112, 112))]
    root, truth = ground_truth_corpus(tmp_path, sample_parents[:2], copies, 10.0, "metaworld_sim")
    gone = [truth["a-00"][0], truth["a-01"][0]]
    corpus = open_robometer(root)
    records, _ = match_corpus(corpus, sample_index.drop(gone), {"metaworld_sim": SAMPLE_SOURCE})
    by_id = {r.trajectory_id: r for r in records}
    assert not any(r.accepted for r in records)
    assert (by_id["a-00"].duplicate_of, by_id["b-00"].duplicate_of) == (None, "a-00")
    assert (by_id["a-01"].duplicate_of, by_id["b-01"].duplicate_of) == (None, "a-01")
    table = match_table(records)
    assert table.column("duplicate_of").to_pylist() == [None, None, "a-00", "a-01"]


def test_candidates_follow_the_source_map_and_the_task(sample_index):
    task = sample_index.entries[0].task
    mapped = candidates(sample_index, "metaworld_sim", task, {"metaworld_sim": SAMPLE_SOURCE})
    assert mapped.reason is None and mapped.task_match == "exact"
    assert len(mapped.entries) == len(sample_index)
    elsewhere = candidates(sample_index, "metaworld_sim", task, {"metaworld_sim": "bridge"})
    assert elsewhere.reason == "no_candidate_parent" and elsewhere.entries == []
    unmapped = candidates(sample_index, "unknown_source", task, {})
    assert unmapped.source_mapping == "unmapped_all_sources" and unmapped.reason is None
    reworded = candidates(
        sample_index,
        "metaworld_sim",
        f"please {task.upper()} now",
        {"metaworld_sim": SAMPLE_SOURCE},
    )
    assert reworded.task_match == "token_overlap" and len(reworded.entries) == len(sample_index)
    # no parent of the task: the frames decide among the source's parents
    other = candidates(
        sample_index, "metaworld_sim", "fold the towel", {"metaworld_sim": SAMPLE_SOURCE}
    )
    assert (other.reason, other.task_match, other.entries) == (None, "task_mismatch", [])
    assert other.other_tasks == tuple(sample_index.task_keys([SAMPLE_SOURCE]))  # read later
    strict = candidates(
        sample_index,
        "metaworld_sim",
        "fold the towel",
        {"metaworld_sim": SAMPLE_SOURCE},
        MatchSettings(across_tasks=False),
    )
    assert strict.reason == "task_mismatch" and strict.entries == []


def test_a_task_mismatch_and_an_unmapped_source_are_recorded(sample_corpus, sample_index):
    root, truth = sample_corpus
    corpus = open_robometer(root)
    trajectory = corpus.trajectories[0]
    frames, times = corpus.frames(trajectory)
    foreign = dict(
        data_source="metaworld_sim",
        task="fold the towel",
        source_map={"metaworld_sim": SAMPLE_SOURCE},
    )
    wrong = match_frames("t", frames, times, sample_index, **foreign)
    # the frames find the parent all the same; the record says the text disagreed
    assert wrong.accepted and wrong.parent_id == truth[trajectory.id][0]
    assert wrong.task_match == "mismatch" and any("every task" in n for n in wrong.notes)
    strict = match_frames(
        "t", frames, times, sample_index, settings=MatchSettings(across_tasks=False), **foreign
    )
    assert (strict.accepted, strict.reason, strict.parent_id) == (False, "task_mismatch", None)
    unmapped = match_frames(
        "t", frames, times, sample_index, data_source="elsewhere", task=trajectory.task
    )
    assert unmapped.accepted and unmapped.parent_id == truth[trajectory.id][0]
    assert any("not mapped" in note for note in unmapped.notes)


def _plain(entry):
    """An entry without where its arrays are (flat offset, partition)."""
    return dataclasses.replace(entry, offset=0, partition="")


def test_the_disk_index_holds_the_same_fingerprints_and_gives_the_same_matches(
    tmp_path, sample_index, sample_corpus, sample_matches, restored_sample
):
    disk = DiskParentIndex.update(tmp_path / "index", [restored_sample])
    assert disk.sources == sample_index.sources and len(disk) == len(sample_index)
    assert disk.frames == sample_index.hashes.shape[-1] and disk.errors == sample_index.errors
    sources = sample_index.sources
    assert disk.task_keys(sources) == sample_index.task_keys(sources)
    on_disk, in_memory = disk.entries_of(sources), sample_index.entries_of(sources)
    assert [_plain(e) for e in on_disk] == [_plain(e) for e in in_memory]
    for a, b in zip(on_disk, in_memory, strict=True):
        for x, y in zip(disk.entry_arrays(a), sample_index.entry_arrays(b), strict=True):
            assert np.array_equal(x, y)
    assert isinstance(disk.entry_arrays(on_disk[0])[0].base, np.memmap)  # mapped, not loaded
    root, _ = sample_corpus
    records, errors = match_corpus(open_robometer(root), disk, {"metaworld_sim": SAMPLE_SOURCE})
    assert errors == [] and match_table(records).equals(match_table(sample_matches))
    reopened = DiskParentIndex(tmp_path / "index")  # what a worker process opens by path
    assert [_plain(e) for e in reopened.entries_of(sources)] == [_plain(e) for e in in_memory]


def test_matching_opens_only_the_partitions_of_the_candidate_tasks(
    tmp_path, sample_index, sample_corpus
):
    """The sample has one task: its parents are given three, so the index has three
    partitions; a video of one task opens that task's alone."""
    tasks = {p: f"insert the peg, part {i % 3}" for i, p in enumerate(sample_index.parent_ids)}
    relabelled = ParentIndex(
        [dataclasses.replace(e, task=tasks[e.parent_id]) for e in sample_index.entries],
        sample_index.steps,
        sample_index.timestamps_ns,
        sample_index.hashes,
    )
    disk = DiskParentIndex.write(tmp_path / "index", relabelled.views())
    assert len(disk.partitions) == 3
    root, truth = sample_corpus
    corpus = open_robometer(root)
    trajectory = corpus.trajectories[0]
    frames, times = corpus.frames(trajectory)
    task = tasks[truth[trajectory.id][0]]
    record = match_frames(
        trajectory.id,
        frames,
        times,
        disk,
        data_source="metaworld_sim",
        task=task,
        source_map={"metaworld_sim": SAMPLE_SOURCE},
    )
    assert record.accepted and record.parent_id == truth[trajectory.id][0]
    [opened] = disk.opened
    assert next(p for p in disk.partitions if p["name"] == opened)["task_key"] == task


def test_the_disk_index_grows_by_dataset_and_replaces_a_restored_again_one(
    tmp_path, restored_sample
):
    from fierce_data.demo import SAMPLE, SAMPLE_CONFIG
    from fierce_data.match.index import dataset_key

    logs = sorted(p for p in SAMPLE.iterdir() if p.is_dir())
    second = tmp_path / "second"
    restore(logs[:2], load_config(SAMPLE_CONFIG), second)
    root = tmp_path / "index"

    def files(index):  # partition file -> modification time
        names = {p["name"] for p in index.partitions}
        return {f: f.stat().st_mtime_ns for f in root.glob("p-*/*") if f.parent.name in names}

    first = files(DiskParentIndex.update(root, [restored_sample]))
    both = DiskParentIndex.update(root, [restored_sample, second])
    assert files(DiskParentIndex(root, [dataset_key(restored_sample)])) == first  # untouched
    assert both.datasets == (dataset_key(restored_sample), dataset_key(second))
    assert len(DiskParentIndex(root, [dataset_key(second)])) == 2  # two parents, one view
    old_partitions = {p["name"] for p in DiskParentIndex(root, [dataset_key(second)]).partitions}
    restore(logs[2:5], load_config(SAMPLE_CONFIG), second)  # restored again: another run key
    again = DiskParentIndex.update(root, [second])
    assert len(again) == 3 and again.datasets == (dataset_key(second),)
    assert not any((root / name).exists() for name in old_partitions)
    assert len(DiskParentIndex(root)) == len(ParentIndex.build([restored_sample])) + 3
    with pytest.raises(ParentIndexError, match="not a parent index"):
        DiskParentIndex(restored_sample)


def test_the_match_table_and_summary_report_rate_and_confidence(sample_matches):
    table = match_table(sample_matches)
    assert table.num_rows == len(sample_matches)
    assert set(table.column("reason").to_pylist()) <= set(REASONS)
    summary = match_summary(table)
    assert summary["trajectories"] == summary["accepted"] == len(sample_matches)
    assert summary["match_rate"] == 1.0
    assert summary["confidence_accepted"]["min"] >= 0.75
    assert summary["reasons"] == {"accepted": len(sample_matches)}
    json.dumps(summary)  # a report can be written as it is


def test_fingerprints_are_stable_under_reencoding_and_tell_frames_apart(sample_parents):
    parent = sample_parents[0]
    first, last = parent.frames[0], parent.frames[-1]
    assert phash(first) == phash(first.copy())
    noisy = np.clip(
        first.astype(int) + np.random.default_rng(0).integers(-3, 4, first.shape), 0, 255
    )
    hashes, informative = fingerprints([first, noisy.astype(np.uint8), last])
    assert informative.all()
    distances = hamming(hashes[0, 0], hashes[0, 0])
    assert distances[0, 1] <= 4 < distances[0, 2]
    blank, informative = fingerprints([np.full((64, 64, 3), 128, np.uint8)])
    assert not informative[0] and blank[0, 0, 0] == 0


def _reference_hash(small: np.ndarray) -> np.ndarray:
    """The hash as its definition states it: the full 32 x 32 DCT-II, the 64 lowest AC
    coefficients in zig-zag order, a bit per coefficient above their median."""
    n = small.shape[-1]
    k = np.arange(n)
    dct = np.sqrt(2.0 / n) * np.cos(np.pi * (2 * k[None, :] + 1) * k[:, None] / (2 * n))
    dct[0] /= np.sqrt(2.0)
    order = sorted(((u, v) for u in range(n) for v in range(n)), key=lambda p: (sum(p), p[0]))
    rows, cols = np.array(order[1:65]).T
    coefficients = (dct @ small.astype(np.float64) @ dct.T)[:, rows, cols]
    bits = coefficients > np.median(coefficients, axis=1, keepdims=True)
    return (bits.astype(np.uint64) << np.arange(64, dtype=np.uint64)).sum(1, dtype=np.uint64)


def test_the_fast_hash_is_the_reference_dct_hash_bit_for_bit(sample_parents):
    from fierce_data.match.fingerprint import dct_hashes

    frames = np.stack([f for p in sample_parents[:3] for f in p.frames]).mean(-1)
    small = np.stack([cv2.resize(f.astype(np.float32), (32, 32)) for f in frames])
    assert len(small) > 50
    assert np.array_equal(dct_hashes(small), _reference_hash(small))


def _reference_align(cost: np.ndarray, steps: np.ndarray, directions, settings: MatchSettings):
    """The alignment's dynamic program one jump at a time (the vectorized one's reference):
    positions, total cost and changes of direction."""
    n, m = cost.shape
    total = np.stack([cost[0]] * len(directions))
    if len(directions) == 2:
        total[1] += settings.reverse_penalty
    back = np.zeros((n, len(directions), m), int)
    came = np.zeros((n, len(directions), m), int)
    for i in range(1, n):
        delta = max(0.0, float(steps[i]))
        best = np.full((len(directions), m), np.inf)
        for k, sign in enumerate(directions):
            for d in range(min(m - 1, int(np.ceil(3 * delta + 3))) + 1):
                penalty = settings.pace_weight * abs(d - delta) / (1.0 + delta)
                for source in range(len(directions)):
                    candidate = np.full(m, np.inf)
                    switch = settings.reverse_penalty if source != k else 0.0
                    if sign > 0:
                        candidate[d:] = total[source, : m - d] + penalty + switch
                    else:
                        candidate[: m - d] = total[source, d:] + penalty + switch
                    better = candidate < best[k]
                    best[k, better], back[i, k, better] = candidate[better], d * sign
                    came[i, k, better] = source
        total = best + cost[i]
    k, j = np.unravel_index(int(np.argmin(total)), total.shape)
    final, positions, reversals = float(total[k, j]), [j], 0
    for i in range(n - 1, 0, -1):
        j, reversals, k = j - back[i, k, j], reversals + (came[i, k, j] != k), came[i, k, j]
        positions.append(j)
    return positions[::-1], final, reversals


@pytest.mark.parametrize("monotone", [True, False])
def test_the_vectorized_alignment_is_the_reference_program(monotone):
    from fierce_data.match.alignment import align

    rng = np.random.default_rng(3)
    settings = MatchSettings(coverage="partial")  # no drift prior: the cost is the distance
    for trial in range(40):
        n, m = int(rng.integers(1, 40)), int(rng.integers(1, 60))
        distances = rng.integers(0, 30, (n, m)).astype(np.float32)
        if trial % 4 == 0:
            distances[:] = 6.0  # ties everywhere: the first (jump, direction) must win
        times = np.sort(rng.uniform(0, 6, n))
        parent_times = np.arange(m) * 0.1
        got = align(distances, times, parent_times, settings, None, 2.0, monotone)
        period = float(np.median(np.diff(parent_times))) if m > 1 else 1.0
        steps = np.diff(times, prepend=times[0]) * got.time_ratio / period
        directions = (1,) if monotone else (1, -1)
        positions, cost, reversals = _reference_align(
            distances.astype(np.float64) / 2.0, steps, directions, settings
        )
        assert got.positions.tolist() == positions, trial
        assert got.cost == cost and got.reversals == reversals, trial


@pytest.mark.parametrize("monotone", [True, False])
@pytest.mark.parametrize("coverage", ["full", "partial"])
def test_aligning_several_parents_at_once_is_aligning_each(monotone, coverage):
    """align_many (one program for the shortlisted parents: different lengths, periods and
    so jump widths, padded) gives each parent exactly its own alignment."""
    from fierce_data.match.alignment import align, align_many

    rng = np.random.default_rng(11)
    settings = MatchSettings(coverage=coverage)
    for trial in range(30):
        n = int(rng.integers(1, 30))
        times = np.sort(rng.uniform(0, 5, n))
        parents = []
        for _ in range(int(rng.integers(1, 6))):
            m = int(rng.integers(1, 50))
            distances = rng.integers(0, 30, (n, m)).astype(np.float32)
            if trial % 3 == 0:
                distances[:] = 6.0  # ties everywhere
            if trial % 3 == 1:  # cheap only along a path of long jumps: the band decides
                distances[:] = 60.0
                path = np.minimum(np.cumsum(rng.integers(0, 12, n)), m - 1)
                distances[np.arange(n), path] = 0.0
            parents.append((distances, np.arange(m) * rng.uniform(0.05, 0.3)))
        informative = rng.random(n) > 0.2
        together = align_many(parents, times, settings, informative, 2.5, monotone)
        for (distances, parent_times), got in zip(parents, together, strict=True):
            alone = align(distances, times, parent_times, settings, informative, 2.5, monotone)
            assert got.positions.tolist() == alone.positions.tolist(), trial
            assert (got.cost, got.reversals, got.time_ratio) == (
                alone.cost,
                alone.reversals,
                alone.time_ratio,
            ), trial
            assert np.array_equal(got.frame_confidence, alone.frame_confidence), trial


@pytest.fixture(scope="module")
def bridge(tmp_path_factory):
    out = tmp_path_factory.mktemp("bridge") / "dataset"
    restore([BRIDGE], load_config(ROOT / "manifests" / "sources" / "oxe" / "bridge.yaml"), out)
    return out


def test_bridge_videos_find_their_parent_and_frames(tmp_path, bridge, local_ray):
    parents = [v for _, v in sorted(parent_videos(bridge, "image_0").items())]
    assert len(parents) == 25
    variants = [
        Variant("bridge-15fps-crop90", 15.0, "retime", 0.90),
        Variant("bridge-other-instruction", 15.0, "retime", 0.90, wrong_task=True),
    ]
    root, truth = ground_truth_corpus(tmp_path / "rbm", parents, variants, 5.0, "bridge")
    index = ParentIndex.build([bridge])
    assert {e.view for e in index.entries} == {"image_0", "image_1", "image_2", "image_3"}
    records, errors = match_corpus(open_robometer(root), index, {"bridge": "bridge"})
    assert errors == []
    # on Ray (each task opening the index from disk): the same match table
    from fierce_data.engine.ray import RayEngine

    on_ray, _ = match_corpus(
        open_robometer(root), index, {"bridge": "bridge"}, batch=7, engine=RayEngine()
    )
    assert match_table(on_ray).equals(match_table(records))
    accuracy = match_accuracy(records, truth)
    assert accuracy["parent_accuracy"] == 1.0, accuracy
    assert accuracy["frame_exact"] >= 0.8 and accuracy["mean_step_error"] <= 0.3, accuracy
    assert {r.view for r in records} == {"image_0"}
    # a video labelled with another parent's instruction: the text finds other parents,
    # the frames its own; the mismatch is recorded
    for record in records:
        other = record.trajectory_id.startswith("bridge-other")
        assert record.task_match == ("mismatch" if other else "exact"), record
    # without its parent, every Bridge video is rejected
    corpus = open_robometer(root)
    for trajectory in corpus.trajectories[:6]:
        parent_id = truth[trajectory.id][0]
        alone = _without_parent(corpus, trajectory, index, parent_id, ("bridge", "bridge"))
        assert not alone.accepted, alone


def test_sentence_embeddings_match_a_paraphrased_task(sample_index):
    from fierce_data.match.candidates import TaskEmbedder

    assert TaskEmbedder.available()  # the [train] extra installs it
    embedder = TaskEmbedder()
    source_map = {"metaworld_sim": SAMPLE_SOURCE}
    paraphrase = "push the peg sideways into the slot"  # word overlap 0.3: below the fallback
    without = candidates(sample_index, "metaworld_sim", paraphrase, source_map)
    assert without.task_match == "task_mismatch" and without.entries == []
    found = candidates(sample_index, "metaworld_sim", paraphrase, source_map, embedder=embedder)
    assert found.task_match == "embedding" and len(found.entries) == len(sample_index)
    unrelated = candidates(
        sample_index, "metaworld_sim", "fold the towel", source_map, embedder=embedder
    )
    assert unrelated.task_match == "task_mismatch" and unrelated.entries == []
