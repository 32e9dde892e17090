"""The RLDS / TFDS reader on the real Bridge fixture (no TensorFlow anywhere)."""

from __future__ import annotations

import shutil
import struct

import cv2
import numpy as np
import polars as pl
import pytest
import yaml

from fierce_data.ingest.rlds import RldsDataset, RldsEpisode, RldsError
from fierce_data.ingest.tf_example import ExampleError, parse_example, parse_example_reference
from fierce_data.ingest.tfrecord import Record, read_records
from fierce_data.restore.rotations import euler_to_rotvec
from fierce_data.restore.run import restore
from fierce_data.source_config import load_config

from .conftest import BRIDGE, ROOT, episodes_of, quarantine_of, steps_of

SHARD = "bridge_dataset-train.tfrecord-00000-of-00001"
VIEWS = ("image_0", "image_1", "image_2", "image_3")


@pytest.fixture(scope="module")
def episodes() -> list[RldsEpisode]:
    assert BRIDGE.exists(), f"the Bridge fixture must be at {BRIDGE}"
    read = list(RldsDataset(BRIDGE).episodes("train"))
    assert all(isinstance(e, RldsEpisode) for e in read), [str(e) for e in read]
    return read


def test_every_episode_and_step(episodes):
    assert len(episodes) == 25
    assert [e.num_steps for e in episodes] == [10] * 25
    for episode in episodes:
        assert episode.steps["is_first"].tolist() == [True] + [False] * 9
        assert episode.steps["action"].shape == (10, 7)
        assert episode.steps["action"].dtype == np.float32
        assert episode.steps["observation/state"].shape == (10, 7)
        assert np.isfinite(episode.steps["action"]).all()
        assert episode.steps["language_embedding"].shape == (10, 512)
    # episode ids count within each source file: the pair is what identifies an episode
    keys = {
        (e.metadata["episode_metadata/file_path"], int(e.metadata["episode_metadata/episode_id"]))
        for e in episodes
    }
    assert len(keys) == 25


def test_all_four_views_decode_for_every_step(episodes):
    decoded = 0
    for episode in episodes:
        for view in VIEWS:
            frames = episode.steps[f"observation/{view}"]
            assert len(frames) == episode.num_steps  # every element of the bytes list
            for frame in frames:
                image = cv2.imdecode(np.frombuffer(frame, np.uint8), cv2.IMREAD_COLOR)
                assert image is not None and image.shape == (64, 64, 3)
                decoded += 1
        # the main view really changes over the episode: not the first frame repeated
        assert len(set(episode.steps["observation/image_0"])) == episode.num_steps
    assert decoded == 25 * 10 * 4


def test_instructions_are_intact(episodes):
    for episode in episodes:
        texts = episode.steps["language_instruction"]
        assert len(texts) == 10 and len(set(texts)) == 1
        assert texts[0] and texts[0] == texts[0].strip() and texts[0].isprintable()
    assert "put cup from counter or drying rack into sink" in {
        e.steps["language_instruction"][0] for e in episodes
    }


def test_a_declared_split_without_its_shard_is_reported():
    dataset = RldsDataset(BRIDGE)
    assert dataset.splits["val"].missing and not dataset.splits["val"].shards
    [problem] = list(dataset.episodes("val"))
    assert isinstance(problem, RldsError)
    assert "bridge_dataset-val.tfrecord-00000-of-00001" in str(problem)
    assert "declared" in str(problem) and "missing" in str(problem)


def _offsets() -> list[int]:
    return [r.offset for r in read_records(BRIDGE / SHARD) if isinstance(r, Record)]


def test_a_flipped_byte_fails_its_checksum_and_the_rest_is_read(tmp_path):
    copy = tmp_path / "bridge"
    shutil.copytree(BRIDGE, copy)
    offsets = _offsets()
    target = offsets[7] + 12 + 500  # inside record 7's payload
    data = bytearray((copy / SHARD).read_bytes())
    data[target] ^= 0x01
    (copy / SHARD).write_bytes(bytes(data))
    read = list(RldsDataset(copy).episodes("train"))
    errors = [e for e in read if isinstance(e, RldsError)]
    assert len(read) == 25 and len(errors) == 1
    assert errors[0].offset == offsets[7]
    assert SHARD in str(errors[0]) and f"byte offset {offsets[7]}" in str(errors[0])
    assert "checksum mismatch (CRC32C)" in str(errors[0])


def test_a_corrupt_length_ends_the_shard_with_a_clear_error(tmp_path):
    copy = tmp_path / "bridge"
    shutil.copytree(BRIDGE, copy)
    offsets = _offsets()
    data = bytearray((copy / SHARD).read_bytes())
    data[offsets[20] + 2] ^= 0x40  # the length field of record 20
    (copy / SHARD).write_bytes(bytes(data))
    read = list(RldsDataset(copy).episodes("train"))
    assert sum(isinstance(e, RldsEpisode) for e in read) == 20
    assert "length checksum mismatch" in str(read[-1]) and read[-1].offset == offsets[20]


def _varint(value: int) -> bytes:
    out = bytearray()
    value &= (1 << 64) - 1
    while True:
        byte, value = value & 0x7F, value >> 7
        out.append(byte | (0x80 if value else 0))
        if not value:
            return bytes(out)


def _len_field(number: int, payload: bytes) -> bytes:
    return _varint(number << 3 | 2) + _varint(len(payload)) + payload


@pytest.mark.parametrize("parse", [parse_example, parse_example_reference])
def test_unpacked_and_negative_numbers_follow_the_protobuf_spec(parse):
    unpacked_floats = b"".join(_varint(1 << 3 | 5) + struct.pack("<f", v) for v in (1.5, -2.0))
    unpacked_ints = b"".join(_varint(1 << 3 | 0) + _varint(v) for v in (-3, 7))
    packed_ints = _len_field(1, _varint(-1) + _varint(300))
    features = b"".join(
        _len_field(1, _len_field(1, key) + _len_field(2, _len_field(kind, body)))
        for key, kind, body in (
            (b"f", 2, unpacked_floats),
            (b"i", 3, unpacked_ints),
            (b"p", 3, packed_ints),
            (b"b", 1, _len_field(1, b"x") + _len_field(1, b"")),
        )
    )
    parsed = parse(_len_field(1, features))
    assert parsed["f"].tolist() == [1.5, -2.0]
    assert parsed["i"].tolist() == [-3, 7]
    assert parsed["p"].tolist() == [-1, 300]
    assert parsed["b"] == [b"x", b""]


def test_upb_and_the_reference_reader_decode_every_record_alike():
    """The fast path (protobuf's upb runtime) against the pure-Python reader, record by
    record of the Bridge shard: same keys, same types, dtypes and values."""
    records = list(read_records(BRIDGE / SHARD))
    assert len(records) == 25
    for record in records:
        fast, reference = parse_example(record.data), parse_example_reference(record.data)
        assert fast.keys() == reference.keys()
        for key, value in reference.items():
            assert type(fast[key]) is type(value), key
            if isinstance(value, list):
                assert fast[key] == value, key
            else:
                assert fast[key].dtype == value.dtype and np.array_equal(fast[key], value), key


def test_a_malformed_example_is_reported_by_the_reference_reader():
    record = next(iter(read_records(BRIDGE / SHARD))).data
    with pytest.raises(ExampleError, match="truncated message|runs past"):
        parse_example(record[:-7])


def test_bridge_restores_through_the_common_pipeline(tmp_path, episodes):
    config = load_config(ROOT / "manifests" / "sources" / "oxe" / "bridge.yaml")
    out = tmp_path / "out"
    report = restore([BRIDGE], config, out)
    assert (report.episodes, report.quarantined, report.candidates) == (25, 1, 26)
    missing = quarantine_of(out).row(0, named=True)
    assert missing["input_path"].endswith("bridge_dataset-val.tfrecord-00000-of-00001")
    steps, restored = steps_of(out), episodes_of(out)
    assert len(steps) == 250 and steps["valid"].all()
    assert set(restored["source_split"]) == {"train"}
    assert set(restored["termination"]) == {"truncation"}  # no is_last: the episodes were cut
    assert restored["outcome"].is_null().all()  # nothing verifies success in RLDS
    assert restored["command_names"][0].to_list() == ["dx", "dy", "dz", "rx", "ry", "rz", "gripper"]
    by_index = {e.index: e for e in episodes}
    for row in restored.iter_rows(named=True):
        source = by_index[row["episode_index"]]
        mine = steps.filter(pl.col("parent_id") == row["parent_id"])
        assert mine["camera_image_0"].to_list() == source.steps["observation/image_0"]
        assert row["task"] == source.steps["language_instruction"][0]
        command = np.stack(mine["command"].to_numpy())
        raw = source.steps["action"].astype(np.float64)
        assert np.allclose(command[:, :3], raw[:, :3], atol=1e-6)  # metres stay metres
        assert np.allclose(command[:, 3:6], euler_to_rotvec(raw[:, 3:6], "xyz"), atol=1e-6)
        assert np.allclose(command[:, 6], 1.0 - raw[:, 6], atol=1e-6)  # 1 = open -> closedness
        assert ((mine["timestamp_ns"]) == pl.Series(np.arange(10) * 200_000_000)).all()  # 5 Hz


BRIDGE_VAL = BRIDGE.parents[1] / "bridge_val" / "bridge_dataset-val.tfrecord-00000-of-00001"


def test_the_bridge_debug_shards_restored_together_give_25_parents(tmp_path):
    """Octo's debug Bridge set: its 25 val episodes are reordered copies of the 25 train
    episodes. Restored together, each execution is one parent and every copy is quarantined
    as its duplicate; split check passes, and catches a copy planted under a new parent id."""
    from typer.testing import CliRunner

    from cli.main import app
    from fierce_data.dataset.split import check_splits

    both = tmp_path / "bridge_dataset" / "1.0.0"
    shutil.copytree(BRIDGE, both)
    shutil.copy(BRIDGE_VAL, both)
    out = tmp_path / "out"
    config = load_config(ROOT / "manifests" / "sources" / "oxe" / "bridge.yaml")
    report = restore([both.parent], config, out)
    assert (report.episodes, report.quarantined) == (25, 25)
    duplicates = quarantine_of(out)
    assert (duplicates["stage"] == "dedupe").all()
    assert duplicates["input_path"].str.contains("-val.tfrecord").all()
    kept = set(episodes_of(out)["parent_id"])
    named = {r.removeprefix("duplicate_of ").split(": ")[0] for r in duplicates["reason"]}
    assert named == kept  # every copy names the parent it duplicates, each once
    assert CliRunner().invoke(app, ["split", "check", str(out)]).exit_code == 0
    # a copy of a train parent, planted under another parent id in another split
    steps = pl.read_parquet(out / "train" / "steps-*.parquet")
    victim = steps["parent_id"][0]
    planted = steps.filter(pl.col("parent_id") == victim).with_columns(
        pl.lit("bridge:planted-copy:0").alias("parent_id")
    )
    (out / "test").mkdir(exist_ok=True)
    planted.write_parquet(out / "test" / "steps-00099.parquet")
    check = check_splits(out)
    assert check.leaks == {}  # no parent id is in two splits ...
    [places] = check.copies.values()  # ... but one recorded episode is
    assert places == ["test:bridge:planted-copy:0", f"train:{victim}"]
    result = CliRunner().invoke(app, ["split", "check", str(out)])
    assert result.exit_code == 1 and "bridge:planted-copy:0" in result.output


def test_a_feature_key_the_dataset_lacks_fails_the_config(tmp_path):
    from fierce_data.source_config import ConfigError, parse_config

    data = yaml.safe_load((ROOT / "manifests" / "sources" / "oxe" / "bridge.yaml").read_text())
    data["command"]["fields"] = ["world_vector"]  # a fractal-style dict action; Bridge's is flat
    missing = r"command.fields\[0\]: .*'action/world_vector'.*'action'"
    with pytest.raises(ConfigError, match=missing):
        restore([BRIDGE], parse_config(data, "bridge variant"), tmp_path / "out")
