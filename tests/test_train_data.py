"""fierce_train.data on sample shards written by the real label stage (the bundled demo)."""

from __future__ import annotations

import pickle
import shutil
from collections import Counter
from itertools import islice
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from torch.utils.data import DataLoader

from fierce_data.dataset.verify import VerifyError
from fierce_data.demo import run_demo
from fierce_data.label.rules import LOSSES
from fierce_train.data.batching import collate
from fierce_train.data.datasets import PreferencePairs, SampleStream
from fierce_train.data.directory import sample_chunk_shape
from fierce_train.data.fields import SampleDataError
from fierce_train.data.frame_cache import CACHE_DIR, FrameCacheError, build_frame_cache

from .conftest import restamp

pytestmark = [
    pytest.mark.filterwarnings("ignore:This DataLoader will create:UserWarning"),
    pytest.mark.filterwarnings("ignore:This process .* is multi-threaded:DeprecationWarning"),
]
SMALL_GROUPS = 37  # rows per row group of the re-chunked copy: several per shard, ragged last


@pytest.fixture(scope="module")
def samples(tmp_path_factory) -> Path:
    """The demo's sample directory: one row group per split, as the label stage writes it
    for this little data."""
    return run_demo(tmp_path_factory.mktemp("demo")).samples


def _copy(samples: Path, out: Path, rewrite) -> Path:
    """A copy of a sample directory with every shard's table passed through ``rewrite``
    (path, table) -> (table, rows per row group)."""
    shutil.copytree(samples, out)
    for shard in sorted(out.glob("*/samples-*.parquet")):
        table, group_rows = rewrite(shard, pq.read_table(shard))
        pq.write_table(table, shard, row_group_size=group_rows)
    return restamp(out)


@pytest.fixture(scope="module")
def chunked(samples, tmp_path_factory) -> Path:
    """The same samples re-written with SMALL_GROUPS rows per row group."""
    out = tmp_path_factory.mktemp("chunked") / "samples"
    return _copy(samples, out, lambda path, table: (table, SMALL_GROUPS))


def _rows(samples: Path, splits) -> list[dict]:
    """Every stored row of ``splits`` in file order, read with pyarrow directly."""
    rows = []
    for split in splits:
        for shard in sorted((samples / split).glob("samples-*.parquet")):
            rows += pq.read_table(shard).to_pylist()
    return rows


def _ids(dataset, workers: int, batch_size: int = 16) -> list[str]:
    loader = DataLoader(dataset, batch_size=batch_size, num_workers=workers, collate_fn=collate)
    return [i for batch in loader for i in batch["sample_id"]]


ALL_SPLITS = ("train", "val", "test", "calib")


def test_the_rechunked_copy_has_several_row_groups(samples, chunked):
    before = pq.ParquetFile(samples / "train" / "samples-00000.parquet").num_row_groups
    after = pq.ParquetFile(chunked / "train" / "samples-00000.parquet").num_row_groups
    train = len(_rows(samples, ["train"]))
    assert before == 1 and after == -(-train // SMALL_GROUPS) > 1


@pytest.mark.parametrize("world_size", [1, 2, 3])
@pytest.mark.parametrize("workers", [0, 2, 3])
def test_every_sample_once_over_workers_and_ranks(chunked, workers, world_size):
    expected = [r["sample_id"] for r in _rows(chunked, ALL_SPLITS)]
    seen, per_rank = [], []
    for rank in range(world_size):
        stream = SampleStream(chunked, ALL_SPLITS, frame_size=8, rank=rank, world_size=world_size)
        ids = _ids(stream, workers)
        assert len(ids) == len(stream)
        seen += ids
        per_rank.append(len(ids))
    assert len(seen) == len(expected) > 1000
    assert Counter(seen) == Counter(expected)  # no duplicate, no skip
    assert max(per_rank) - min(per_rank) <= 1  # ranks stay in step
    if workers == 0 and world_size == 1:
        assert seen == expected  # unshuffled: the stored order


def test_shuffled_epochs_still_yield_every_sample_once(chunked):
    expected = Counter(r["sample_id"] for r in _rows(chunked, ALL_SPLITS))
    seen = []
    for rank in range(2):
        stream = SampleStream(
            chunked, ALL_SPLITS, frame_size=8, shuffle=True, seed=3, rank=rank, world_size=2
        )
        stream.set_epoch(5)
        seen += _ids(stream, workers=3)
    assert Counter(seen) == expected


def test_one_row_group_is_shared_by_every_worker(samples):
    """The demo writes a split as one row group; its rows are still cut into contiguous runs,
    one per worker: the first sample of each worker's run starts each third."""
    stream = SampleStream(samples, "train", frame_size=8)
    loader = DataLoader(stream, batch_size=1, num_workers=3, collate_fn=collate)
    firsts = []
    for batch in loader:  # workers deliver in turn: items 0, 1, 2 are each worker's first
        firsts += batch["sample_id"]
        if len(firsts) == 3:
            break
    ids = [r["sample_id"] for r in _rows(samples, ["train"])]
    assert firsts == [ids[0], ids[len(ids) // 3], ids[2 * len(ids) // 3]]


def test_shuffle_is_deterministic_per_seed_and_epoch(chunked):
    def order(epoch: int, seed: int = 7) -> list[str]:
        stream = SampleStream(
            chunked, ("val", "test", "calib"), frame_size=8, shuffle=True, seed=seed,
            shuffle_buffer=16,
        )  # fmt: skip
        stream.set_epoch(epoch)
        return _ids(stream, workers=2)

    stored = [r["sample_id"] for r in _rows(chunked, ("val", "test", "calib"))]
    first = order(1)
    assert first == order(1)  # same seed and epoch, a new stream: the same order
    assert sorted(first) == sorted(stored) and first != stored
    assert order(2) != first and sorted(order(2)) == sorted(first)
    assert order(1, seed=8) != first


def test_kind_filter_keeps_only_those_kinds(chunked):
    stored = [r for r in _rows(chunked, ["train"]) if r["sample_kind"] in ("rewound", "reversed")]
    stream = SampleStream(chunked, "train", sample_kinds=("rewound", "reversed"), frame_size=8)
    items = list(stream)
    assert [i["sample_id"] for i in items] == [r["sample_id"] for r in stored]
    assert len(items) == len(stream) == len(stored) > 0
    assert {i["sample_kind"] for i in items} == {"rewound", "reversed"}


@pytest.fixture(scope="module")
def decoded(samples):
    """Every sample of every split, decoded at 16x16, beside its stored row."""
    stream = SampleStream(samples, ALL_SPLITS, frame_size=16)
    assert stream.chunk_shape == (8, 4)
    return list(zip(list(stream), _rows(samples, ALL_SPLITS), strict=True))


def test_chunk_shape_comes_from_the_data(samples):
    rows = _rows(samples, ALL_SPLITS)
    chunks = [r["chunk"] for r in rows if r["chunk"]]
    assert sample_chunk_shape(samples) == (8, 4)
    assert max(len(c) for c in chunks) == 8 and max(len(c[0]) for c in chunks) == 4


def test_shapes_dtypes_and_ranges(decoded):
    horizon, dims = 8, 4
    for item, row in decoded:
        w = len(row["frames"])
        assert item["frames"].shape == (w, 3, 16, 16) and item["frames"].dtype == torch.float32
        assert item["frames"].min() >= 0 and item["frames"].max() <= 1
        assert item["frames"].std() > 0  # real images, not zeros
        assert item["frames_valid"].all() and item["frames_valid"].shape == (w,)
        assert item["future_frame"].shape == (3, 16, 16)
        assert item["chunk"].shape == item["rank_plus"].shape == item["rank_minus"].shape
        assert item["chunk"].shape == (horizon, dims)
        assert item["chunk_valid"].dtype == torch.bool and item["chunk_valid"].shape == (horizon,)
        assert item["masks"].shape == (5,) and item["masks"].dtype == torch.float32
        assert item["chunk_length"].dtype == torch.int64
        assert item["progress_targets"].shape == item["progress_known"].shape == (w,)
        for key in ("sample_id", "parent_id", "split", "source", "sample_kind", "task"):
            assert isinstance(item[key], str) and item[key] == (row[key] or "")


def test_no_nan_anywhere(decoded):
    floats = 0
    for item, _row in decoded:
        for key, value in item.items():
            if isinstance(value, torch.Tensor) and value.is_floating_point():
                assert torch.isfinite(value).all(), key
                floats += 1
    assert floats > 1000


def test_targets_and_masks_equal_the_shard_columns(decoded):
    kinds = Counter()
    for item, row in decoded:
        assert item["sample_id"] == row["sample_id"]
        assert item["masks"].tolist() == [float(row[f"mask_{loss}"]) for loss in LOSSES]
        chunk = row["chunk"]
        if chunk is None:
            assert not item["chunk_valid"].any() and item["chunk"].abs().sum() == 0
            assert item["chunk_length"] == 0
        else:
            h, d = len(chunk), len(chunk[0])
            assert torch.equal(item["chunk"][:h, :d], torch.tensor(chunk, dtype=torch.float32))
            assert item["chunk"][h:].abs().sum() == 0 and item["chunk"][:, d:].abs().sum() == 0
            assert item["chunk_valid"].sum() == h and item["chunk_dims"].sum() == d
            assert item["chunk_executed"].sum() == row["chunk_length"] == item["chunk_length"]
        if row["remaining_steps"] is not None and row["t_max_steps"]:
            ratio = row["remaining_steps"] / row["t_max_steps"]
            assert item["remaining"].item() == pytest.approx(ratio)
            assert 0 <= item["remaining"] <= 1 and item["has_remaining"]
            assert item["remaining_steps"] == row["remaining_steps"]
        else:
            assert item["remaining"] == 0 and not item["has_remaining"]
        targets = row["progress_targets"] or [None] * len(row["frames"])
        for value, known, stored in zip(
            item["progress_targets"], item["progress_known"], targets, strict=True
        ):
            assert bool(known) == (stored is not None)
            assert value.item() == pytest.approx(0.0 if stored is None else stored)
        assert item["progress_target"].item() == pytest.approx(row["progress_target"] or 0.0)
        assert item["failure_target"].item() == (row["failure_target"] or 0.0)
        assert item["failure_weight"].item() == pytest.approx(row["failure_weight"] or 0.0)
        if row["mask_failure"]:
            assert item["failure_weight"] > 0
        assert bool(item["has_future"]) == (row["future_frame"] is not None)
        state = row["future_state"]
        assert bool(item["has_future_state"]) == (state is not None)
        stored_state = torch.tensor(state or [], dtype=torch.float32)
        assert torch.equal(item["future_state"][: len(stored_state)], stored_state)
        assert item["future_state"][len(stored_state) :].abs().sum() == 0
        kinds["future_state"] += state is not None
        if row["ranking_chunks_plus"]:
            plus, minus = row["ranking_chunks_plus"][0], row["ranking_chunks_minus"][0]
            h = len(plus)
            assert torch.equal(item["rank_plus"][:h], torch.tensor(plus, dtype=torch.float32))
            assert torch.equal(item["rank_minus"][:h], torch.tensor(minus, dtype=torch.float32))
            assert item["rank_success_plus"] > item["rank_success_minus"]
            assert item["has_rank"]
            kinds["ranking"] += 1
        else:
            assert not item["has_rank"] and item["rank_plus"].abs().sum() == 0
        kinds[item["sample_kind"]] += 1
    # the demo has every kind of sample this test distinguishes
    assert kinds["ranking"] >= 1 and kinds["trajectory"] >= 1 and kinds["rewound"] >= 1
    assert kinds["future_state"] > 10
    masks = torch.stack([item["masks"] for item, _ in decoded])
    assert masks.sum(0).min() > 0  # every loss supervised by some sample
    assert (masks == 0).any(0).all()  # and masked for some


def _rgb(data: bytes) -> np.ndarray:
    return cv2.cvtColor(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR), 4)


def test_frames_equal_a_direct_decode_of_the_stored_bytes(samples):
    rows = {r["sample_id"]: r for r in _rows(samples, ["val"])}
    native = SampleStream(samples, "val", frame_size=128)
    half = SampleStream(samples, "val", frame_size=64)
    futures = 0
    for item, small in zip(native, half, strict=True):
        row = rows[item["sample_id"]]
        for i, data in enumerate(row["frames"]):
            expected = _rgb(data)
            assert expected.shape == (128, 128, 3)  # the sample's frames: no resize at 128
            exact = torch.from_numpy(expected).permute(2, 0, 1).float() / 255
            assert torch.equal(item["frames"][i], exact)
            # at 64: each pixel the mean of its 2x2 block of the stored frame
            pooled = exact.reshape(3, 64, 2, 64, 2).mean(dim=(2, 4))
            assert (small["frames"][i] - pooled).abs().max() <= 0.5 / 255 + 1e-6
        if row["future_frame"] is not None:
            expected = torch.from_numpy(_rgb(row["future_frame"])).permute(2, 0, 1).float() / 255
            assert torch.equal(item["future_frame"], expected)
            futures += 1
        else:
            assert item["future_frame"].abs().sum() == 0
    assert futures > 10


def test_collate_pads_windows_and_keeps_strings(samples):
    stream = SampleStream(samples, "val", sample_kinds=("window", "trajectory"), frame_size=16)
    items = list(stream)
    windows = [i for i in items if i["sample_kind"] == "window"][:3]
    trajectory = next(i for i in items if i["sample_kind"] == "trajectory")
    batch = collate([*windows, trajectory])
    assert batch["frames"].shape == (4, 8, 3, 16, 16)
    assert batch["frames_valid"].sum(1).tolist() == [3, 3, 3, 8]
    assert batch["frames"][0, 3:].abs().sum() == 0 and not batch["progress_known"][0, 3:].any()
    assert torch.equal(batch["frames"][3], trajectory["frames"])
    assert batch["masks"].shape == (4, 5) and batch["chunk"].shape == (4, 8, 4)
    assert batch["sample_id"] == [i["sample_id"] for i in [*windows, trajectory]]
    assert isinstance(batch["task"], list) and all(isinstance(t, str) for t in batch["task"])


def test_preference_pairs_resolve_to_their_samples(chunked):
    stored = pq.read_table(chunked / "preferences.parquet").to_pylist()
    train = sorted((p for p in stored if p["split"] == "train"), key=lambda p: p["pair_id"])
    rows = {r["sample_id"]: r for r in _rows(chunked, ["train"])}
    pairs = PreferencePairs(chunked, "train", frame_size=128, block_pairs=4, cache_row_groups=1)
    got = list(pairs)
    assert len(got) == len(pairs) == len(train) > 10
    kinds = set()
    for pair, expected in zip(got, train, strict=True):
        assert pair["pair_id"] == expected["pair_id"]
        for side in ("chosen", "rejected"):
            sample = pair[side]
            row = rows[expected[f"{side}_sample_id"]]
            assert sample["sample_id"] == row["sample_id"]
            assert sample["parent_id"] == expected[f"{side}_parent_id"]
            first = torch.from_numpy(_rgb(row["frames"][0])).permute(2, 0, 1).float() / 255
            assert torch.equal(sample["frames"][0], first)
            assert sample["masks"].tolist() == [float(row[f"mask_{x}"]) for x in LOSSES]
        assert pair["chosen"]["masks"][LOSSES.index("preference")] == 1
        kinds.add(pair["pair_kind"])
    assert {"rewound", "reversed", "quality"} <= kinds
    batch = collate(got[:6])
    assert batch["chosen"]["frames"].shape[:2] == (6, 8) and len(batch["pair_id"]) == 6
    assert torch.isfinite(batch["margin"]).all() and not batch["has_margin"].any()


def test_preference_pairs_once_over_workers_and_ranks(chunked):
    all_pairs = PreferencePairs(chunked, "train", frame_size=8)
    expected = [p["pair_id"] for p in all_pairs.pairs]
    seen = []
    for rank in range(2):
        pairs = PreferencePairs(
            chunked, "train", frame_size=8, shuffle=True, seed=1, rank=rank, world_size=2
        )
        loader = DataLoader(pairs, batch_size=4, num_workers=2, collate_fn=collate)
        seen += [i for batch in loader for i in batch["pair_id"]]
    assert Counter(seen) == Counter(expected) and len(seen) == len(expected)
    only = PreferencePairs(chunked, "train", pair_kinds="quality", frame_size=8)
    assert {p["pair_kind"] for p in only} == {"quality"} and 0 < len(only) < len(expected)


def test_unknown_split_missing_directory_and_empty_split(samples, tmp_path):
    with pytest.raises(ValueError, match="unknown split 'nope'"):
        SampleStream(samples, "nope")
    with pytest.raises(ValueError, match="unknown split 'nope'"):
        PreferencePairs(samples, "nope")
    with pytest.raises(ValueError, match="no samples of split 'ood'"):
        SampleStream(samples, ["train", "ood"])
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "absent")):
        SampleStream(tmp_path / "absent", "train")
    with pytest.raises(ValueError, match="unknown sample kind 'windows'"):
        SampleStream(samples, "train", sample_kinds="windows")
    with pytest.raises(ValueError, match="rank 2 is not in"):
        SampleStream(samples, "train", rank=2, world_size=2)


def _edited(samples: Path, out: Path, edit) -> Path:
    """A copy whose val shard has ``edit(list of rows)`` applied."""

    def rewrite(path, table):
        if path.parent.name != "val":
            return table, 1 << 20
        rows = table.to_pylist()
        edit(rows)
        return pa.Table.from_pylist(rows, schema=table.schema), 1 << 20

    return _copy(samples, out, rewrite)


def test_bad_rows_raise_errors_naming_file_and_field(samples, tmp_path):
    def corrupt_frame(rows):
        rows[0]["frames"][1] = b"not a jpeg"

    bad = _edited(samples, tmp_path / "frame", corrupt_frame)
    for batch_size in (None, 4):
        with pytest.raises(SampleDataError, match=r"val/samples-00000\.parquet.*'frames\[1\]'"):
            list(SampleStream(bad, "val", frame_size=8, batch_size=batch_size))

    def null_failure_target(rows):
        row = next(r for r in rows if r["chunk"] is not None and r["failure_target"] is None)
        row["mask_failure"] = 1

    bad = _edited(samples, tmp_path / "mask", null_failure_target)
    with pytest.raises(SampleDataError, match="mask_failure is 1 but field 'failure_target'"):
        list(SampleStream(bad, "val", frame_size=8))

    def nan_progress(rows):
        next(r for r in rows if r["progress_target"] is not None)["progress_target"] = np.nan

    bad = _edited(samples, tmp_path / "nan", nan_progress)
    with pytest.raises(SampleDataError, match=r"samples-00000\.parquet.*'progress_target'"):
        list(SampleStream(bad, "val", frame_size=8))

    with pytest.raises(SampleDataError, match=r"field 'chunk' has shape \(8, 4\), larger"):
        list(SampleStream(samples, "val", frame_size=8, chunk_shape=(4, 4)))

    shutil.copytree(samples, tmp_path / "nocolumn")
    shard = tmp_path / "nocolumn" / "val" / "samples-00000.parquet"
    pq.write_table(pq.read_table(shard).drop_columns(["mask_ranking"]), shard)
    restamp(tmp_path / "nocolumn")
    with pytest.raises(SampleDataError, match=r"val/samples-00000\.parquet.*'mask_ranking'"):
        SampleStream(tmp_path / "nocolumn", "val", chunk_shape=(8, 4))


def _same(a, b, where: str) -> None:
    """Equal decoded values: tensors of the same dtype, shape and elements, lists alike."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor), where
        assert (a.dtype, a.shape) == (b.dtype, b.shape), where
        assert torch.equal(a, b), where
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{k}]")
    else:
        assert a == b, where


def _same_samples(a: dict, b: dict, where: str) -> None:
    assert sorted(a) == sorted(b), where
    for key in a:
        _same(a[key], b[key], f"{where}: {key}")


def _edge_cases(rows):
    """Rows with what the label stage writes only now and then: no frame at a window
    position, no future frame, unknown progress, states and past commands partly unknown, an
    empty or no chunk, unknown remaining time."""
    windows = [
        r
        for r in rows
        if r["sample_kind"] == "window" and r["chunk"] and r["progress_targets"]
        if r["window_states"] and r["past_commands"]
    ]
    assert len(windows) >= 12
    for k, row in enumerate(windows[:12]):
        if k % 6 == 0:
            row["frames"][0] = None
            row["future_frame"], row["mask_dynamics"] = None, 0
        if k % 6 == 1:
            row["progress_targets"] = None
            row["window_states"] = None
        if k % 6 == 2:
            row["progress_targets"][1] = None
            row["window_states"][0] = None
            row["remaining_steps"] = None
        if k % 6 == 3:
            row["past_commands"][0] = None
            row["past_commands_length"] = 2
        if k % 6 == 4:
            row["chunk"] = [] if k < 6 else None
            row["t_max_steps"] = 0
            for loss in ("dynamics", "failure", "ranking"):
                row[f"mask_{loss}"] = 0
        if k % 6 == 5:
            row["past_commands"] = [None] * len(row["past_commands"])
            row["future_state"] = None


def test_the_column_wise_decoder_is_the_row_decoder(samples, tmp_path):
    """SampleDecoder.block (the fast path SampleStream uses) against SampleDecoder.__call__
    (the row-by-row reference) on every row of every split, edge cases included, at the
    stored size and resized; rows with ranking chunks are the reference's own."""
    edited = _edited(samples, tmp_path / "edges", _edge_cases)
    fast = 0
    for size in (128, 24):
        decoder = SampleStream(edited, "val", frame_size=size).decoder
        for split in ALL_SPLITS:
            for shard in sorted((edited / split).glob("samples-*.parquet")):
                table = pq.read_table(shard)
                block = decoder.block(table, f"{shard}")
                for i, row in enumerate(table.to_pylist()):
                    expected = decoder(row, f"{shard}")
                    _same_samples(block.item(i), expected, f"{shard} row {i}")
                fast += block.n - len(block.slow)
                ranked = [bool(r["ranking_chunks_plus"]) for r in table.to_pylist()]
                assert sorted(block.slow) == [i for i, r in enumerate(ranked) if r]
    assert fast > 1000


@pytest.mark.parametrize("shuffle", [False, True])
def test_batches_of_the_stream_are_collated_samples(chunked, shuffle):
    """batch_size: the stream's batches equal collate of its samples in the same order,
    batches that span row groups and that mix rows with ranking chunks in included."""
    options = dict(sample_kinds=None, shuffle=shuffle, seed=3, shuffle_buffer=50)
    items = list(SampleStream(chunked, "train", **options))
    batches = list(SampleStream(chunked, "train", batch_size=16, **options))
    assert len(batches) == -(-len(items) // 16)
    for k, batch in enumerate(batches):
        _same_samples(batch, collate(items[16 * k : 16 * k + 16]), f"batch {k}")
    assert any(len(set(b["trajectory_id"])) > 1 and any(b["has_rank"]) for b in batches)
    stream = SampleStream(chunked, "train", batch_size=16, **options)
    workers = DataLoader(stream, batch_size=None, num_workers=2)
    assert Counter(i for b in workers for i in b["sample_id"]) == Counter(
        i["sample_id"] for i in items
    )


def test_a_batch_crosses_processes_as_one_tensor_per_dtype(samples):
    """collate's Batch pickles (as a DataLoader worker's queue does) into one tensor per
    dtype and unpickles into views equal to what was sent."""
    from multiprocessing.reduction import ForkingPickler

    batch = collate(list(SampleStream(samples, "val", frame_size=16))[:8])
    received = pickle.loads(ForkingPickler.dumps(batch))
    _same_samples(received, batch, "received")
    tensors = [v for v in received.values() if isinstance(v, torch.Tensor)]
    storages = {t.untyped_storage().data_ptr() for t in tensors}
    assert len(tensors) > 30 and len(storages) == len({t.dtype for t in tensors})


def _distributed_worker(rank: int, world_size: int, samples: str, init: str, out: str) -> None:
    dist.init_process_group("gloo", init_method=init, rank=rank, world_size=world_size)
    try:
        stream = SampleStream(Path(samples), "val", frame_size=8, shuffle=True, seed=2)
        ids = [item["sample_id"] for item in stream]
        gathered: list = [None] * world_size
        dist.all_gather_object(gathered, (len(stream), ids))
        if rank == 0:
            torch.save(gathered, out)
    finally:
        dist.destroy_process_group()


def test_ranks_of_an_initialized_process_group_share_the_samples(samples, tmp_path):
    out = tmp_path / "ids.pt"
    init = f"file://{tmp_path / 'rendezvous'}"
    mp.spawn(_distributed_worker, args=(2, str(samples), init, str(out)), nprocs=2, join=True)
    gathered = torch.load(out, weights_only=True)
    expected = [r["sample_id"] for r in _rows(samples, ["val"])]
    half = len(expected) // 2  # the two ranks split the rows, one more on the second if odd
    assert [len(ids) for _, ids in gathered] == [n for n, _ in gathered]
    assert sorted(n for n, _ in gathered) == [half, len(expected) - half]
    assert Counter(gathered[0][1] + gathered[1][1]) == Counter(expected)


def test_the_loader_refuses_shards_that_differ_from_the_manifest(samples, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(samples, copy)
    shard = copy / "val" / "samples-00000.parquet"
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0x01
    shard.write_bytes(bytes(data))
    with pytest.raises(VerifyError, match=r"val/samples-00000\.parquet: sha256 differs"):
        SampleStream(copy, "val", frame_size=8)
    shard.write_bytes(bytes(data[: len(data) // 2]))
    with pytest.raises(VerifyError, match="bytes, the manifest says"):
        SampleStream(copy, "val", frame_size=8)


def _streams_equal(samples: Path, split: str, **options) -> int:
    """The stream with the frame cache yields what it yields without; returns the count."""
    cached = SampleStream(samples, split, frame_cache=True, **options)
    decoded = SampleStream(samples, split, frame_cache=False, **options)
    count = 0
    for count, (a, b) in enumerate(zip(cached, decoded, strict=True), 1):
        _same_samples(a, b, f"{split} item {count}")
    return count


def test_the_frame_cache_gives_the_samples_the_decoder_gives(chunked, tmp_path):
    """Built once (fierce train cache), the cache serves every split, row groups and shuffled
    row subsets, batched or not, in DataLoader workers too, edge cases (missing frames) and
    an undecodable frame included, which still raises its error when reached."""
    root = build_frame_cache(chunked, 24)
    assert (root / "manifest.json").exists()
    for split in ALL_SPLITS:
        for batch_size in (None, 16):
            options = dict(frame_size=24, shuffle=True, seed=5, batch_size=batch_size)
            assert _streams_equal(chunked, split, **options) > 0
    stream = SampleStream(chunked, "train", frame_size=24, batch_size=16)
    assert stream.frame_cache_status.startswith("frames from")
    workers = DataLoader(stream, batch_size=None, num_workers=2)
    assert Counter(i for b in workers for i in b["sample_id"]) == Counter(
        i["sample_id"] for i in SampleStream(chunked, "train", frame_size=24, frame_cache=False)
    )

    def edges_and_a_bad_frame(rows):
        _edge_cases(rows)
        rows[-1]["frames"][1] = b"not a jpeg"

    edited = _edited(chunked, tmp_path / "edges", edges_and_a_bad_frame)
    build_frame_cache(edited, 24)
    with pytest.raises(SampleDataError, match=r"'frames\[1\]'"):
        list(SampleStream(edited, "val", frame_size=24, frame_cache=True))
    cached, decoded = (
        SampleStream(edited, "val", frame_size=24, frame_cache=use) for use in (True, False)
    )
    good = len(decoded) - 1  # every row before the bad one (the last)
    for k, (a, b) in enumerate(zip(islice(cached, good), islice(decoded, good), strict=True)):
        _same_samples(a, b, f"edited val item {k}")
    assert good > 12


def test_a_stale_or_damaged_frame_cache_is_not_used(samples, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(samples, copy)
    build_frame_cache(copy, 16)
    with pytest.raises(FrameCacheError, match="no frame cache of 20 px"):
        SampleStream(copy, "val", frame_size=20, frame_cache=True)
    assert "no frame cache" in SampleStream(copy, "val", frame_size=20).frame_cache_status

    cached = next((copy / CACHE_DIR / "16px" / "val").glob("*.npy"))
    data = bytearray(cached.read_bytes())
    data[-5] ^= 0x01
    cached.write_bytes(bytes(data))
    with pytest.raises(FrameCacheError, match=r"val/samples-00000\.npy: sha256 differs"):
        SampleStream(copy, "val", frame_size=16, frame_cache=True)
    assert _streams_equal_without_cache(copy)

    build_frame_cache(copy, 16)  # rebuilt, then the samples written again
    shard = copy / "val" / "samples-00000.parquet"
    pq.write_table(pq.read_table(shard).slice(1), shard)
    restamp(copy)
    with pytest.raises(FrameCacheError, match="stale"):
        SampleStream(copy, "val", frame_size=16, frame_cache=True)
    assert _streams_equal_without_cache(copy)


def _streams_equal_without_cache(samples: Path) -> bool:
    """The default stream, whose cache is unusable, decodes: the same as one told not to."""
    auto = SampleStream(samples, "val", frame_size=16)
    assert auto.frame_cache is None and auto.frame_cache_status.startswith("frames decoded")
    plain = SampleStream(samples, "val", frame_size=16, frame_cache=False)
    for k, (a, b) in enumerate(zip(auto, plain, strict=True)):
        _same_samples(a, b, f"item {k}")
    return True
