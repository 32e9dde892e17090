"""Damaged inputs and reused outputs: nothing lost, nothing silently wrong (one test per
defect found and fixed). Every log is written by the real rosbags or mcap writers,
then damaged the way disks and copies damage files."""

from __future__ import annotations

import shutil
import signal
import struct
import subprocess
import sys

import polars as pl
import pytest
import yaml
from mcap.reader import make_reader
from typer.testing import CliRunner

from cli.main import app
from fierce_data.dataset import shards, writer
from fierce_data.dataset.output import OutputError, exclusive
from fierce_data.dataset.split import SplitSpec
from fierce_data.dataset.verify import read_manifest, verify
from fierce_data.ingest.rlds import RldsDataset
from fierce_data.ingest.tfrecord import Record, masked_crc, read_records
from fierce_data.label.run import label_dataset
from fierce_data.restore.run import restore
from fierce_data.sim.reaching import ReachingEpisode, write_reaching_log
from fierce_data.source_config import ConfigError, load_config

from .conftest import (
    BRIDGE,
    ROOT,
    config_with,
    episodes_of,
    quarantine_of,
    rewrite_with_mcap_writer,
)


@pytest.fixture(scope="module")
def reaching_bag(tmp_path_factory):
    """A ROS2 MCAP bag of a 3 s reaching episode (rosbags' writer)."""
    return write_reaching_log(
        tmp_path_factory.mktemp("bag"), "reach", "ros2_mcap", ReachingEpisode(seed=1, duration_s=3)
    )


def _zero(path, fraction: float, count: int = 300) -> None:
    data = bytearray(path.read_bytes())
    start = int(len(data) * fraction)
    data[start : start + count] = bytes(count)
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("bare", [False, True], ids=["ros2-bag", "bare-mcap"])
def test_a_log_that_ends_short_of_its_declared_counts_is_quarantined(tmp_path, reaching_bag, bare):
    """Zeroed bytes end the reader early: the shorter episode must not pass for the whole
    recording with its verified outcome (ROS2 metadata.yaml and the MCAP statistics both
    declare how many messages each topic holds)."""
    damaged = tmp_path / "damaged"
    shutil.copytree(reaching_bag, damaged)
    storage = next(damaged.glob("*.mcap"))
    _zero(storage, 0.3)
    log = damaged
    if bare:
        log = tmp_path / "damaged.mcap"
        shutil.move(storage, log)
    report = restore([log], config_with(), tmp_path / "out")
    assert report.episodes == 0 and report.quarantined == 1
    (row,) = quarantine_of(tmp_path / "out").to_dicts()
    assert row["input_path"] == str(log) and row["topic"]
    assert "declares" in row["reason"] and "could be read" in row["reason"]


def test_a_flipped_bit_in_a_bare_mcap_fails_its_chunk_crc(tmp_path, reaching_bag):
    clean = tmp_path / "clean.mcap"
    rewrite_with_mcap_writer(next(reaching_bag.glob("*.mcap")), clean)
    assert restore([clean], config_with(), tmp_path / "clean-out").episodes == 1
    with clean.open("rb") as handle:
        pose = next(
            m.data for _, c, m in make_reader(handle).iter_messages() if c.topic == "/joint_states"
        )
    data = bytearray(clean.read_bytes())
    at = data.find(pose) + len(pose) - 3  # inside the last position value
    data[at] ^= 0x10
    flipped = tmp_path / "flipped.mcap"
    flipped.write_bytes(bytes(data))
    report = restore([flipped], config_with(), tmp_path / "out")
    assert report.episodes == 0 and report.quarantined == 1
    assert "crc" in quarantine_of(tmp_path / "out")["reason"][0].lower()
    assert not (tmp_path / "out" / "train").exists() or episodes_of(tmp_path / "out").is_empty()


@pytest.fixture(scope="module")
def reaching_logs(tmp_path_factory):
    logs = tmp_path_factory.mktemp("logs")
    for seed in range(3):
        write_reaching_log(
            logs, f"reach-{seed}", "ros1", ReachingEpisode(seed=seed, duration_s=1.5)
        )
    return logs


ALL_TRAIN = SplitSpec(ratios={"train": 1.0})
ALL_VAL = SplitSpec(ratios={"val": 1.0})


def test_restore_removes_only_files_it_wrote(tmp_path, reaching_logs):
    out = tmp_path / "out"
    restore([reaching_logs], config_with(), out, split_spec=ALL_TRAIN)
    mine = out / "train" / "my-notes.parquet"
    mine.write_bytes(b"a user's file")
    (out / "val").mkdir()
    (out / "val" / "steps-00007.parquet").write_bytes(b"a user's file with a shard-like name")
    restore([reaching_logs], config_with(), out, split_spec=ALL_VAL)  # rewrites every file
    assert mine.read_bytes() == b"a user's file"
    assert (out / "val" / "steps-00007.parquet").exists()
    assert not (out / "train" / "episodes.parquet").exists()  # the earlier run's, now stale
    assert episodes_of(out)["split"].unique().to_list() == ["val"]


def test_the_files_of_a_killed_run_are_removed_by_the_next(tmp_path, reaching_logs, monkeypatch):
    out = tmp_path / "out"
    real = shards.write_table_atomic

    def killed(path, table):
        if path.name == "quarantine.parquet":  # shards and episode tables are written by now
            (path.parent / f".{path.name}.4242.tmp").write_bytes(b"half a file")
            raise KeyboardInterrupt
        real(path, table)

    monkeypatch.setattr(writer, "write_table_atomic", killed)
    with pytest.raises(KeyboardInterrupt):
        restore([reaching_logs], config_with(), out, split_spec=ALL_TRAIN)
    assert (out / "train" / "episodes.parquet").exists() and not (out / "manifest.json").exists()
    monkeypatch.setattr(writer, "write_table_atomic", real)
    work = next((out / ".work").rglob("record.json")).parent
    (work / ".episode-0.arrow.4242.tmp").write_bytes(b"half a work file")
    restore([reaching_logs], config_with(), out, split_spec=ALL_VAL)
    assert not list((out / ".work").rglob("*.tmp"))
    assert not (out / "train" / "episodes.parquet").exists()
    assert not list(out.glob("train/steps-*.parquet")) and not list(out.glob(".*.tmp"))
    listed = {f["path"] for f in read_manifest(out)["files"]}
    written = {str(p.relative_to(out)) for p in out.rglob("*.parquet") if ".work" not in p.parts}
    assert written == listed


def test_a_symlinked_split_directory_out_of_the_output_is_refused(tmp_path, reaching_logs):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "episodes.parquet").write_bytes(b"someone else's table")
    out = tmp_path / "out"
    restore([reaching_logs], config_with(), out, split_spec=ALL_VAL)
    (out / "train").symlink_to(elsewhere, target_is_directory=True)
    with pytest.raises(OutputError, match="leads outside"):
        restore([reaching_logs], config_with(), out, split_spec=ALL_TRAIN)
    assert (elsewhere / "episodes.parquet").read_bytes() == b"someone else's table"
    assert sorted(p.name for p in elsewhere.iterdir()) == ["episodes.parquet"]


def test_two_runs_into_one_output_do_not_write_at_once(tmp_path, reaching_logs):
    out = tmp_path / "out"
    with exclusive(out), pytest.raises(OutputError, match="another fierce run"):
        restore([reaching_logs], config_with(), out)
    assert not (out / "manifest.json").exists()
    assert restore([reaching_logs], config_with(), out).episodes == 3  # free again


def test_the_lock_of_a_killed_run_is_released(tmp_path):
    out = tmp_path / "out"
    code = (
        "import sys, time; from pathlib import Path; from fierce_data.dataset.output import "
        "exclusive\nwith exclusive(Path(sys.argv[1])):\n    print('locked', flush=True)\n"
        "    time.sleep(60)"
    )
    holder = subprocess.Popen([sys.executable, "-c", code, str(out)], stdout=subprocess.PIPE)
    assert holder.stdout.readline().strip() == b"locked"
    with pytest.raises(OutputError, match="pid"), exclusive(out):
        pass
    holder.send_signal(signal.SIGKILL)
    holder.wait(timeout=10)
    with exclusive(out):  # the kernel released it with the process
        pass


def test_a_changed_sidecar_is_restored_again_not_taken_from_the_cache(tmp_path, reaching_logs):
    logs = tmp_path / "logs"
    shutil.copytree(reaching_logs, logs)
    out = tmp_path / "out"
    restore([logs], config_with(), out)
    first = episodes_of(out)
    sidecar = logs / "reach-0.outcome.yaml"
    claim = yaml.safe_load(sidecar.read_text())
    sidecar.write_text(yaml.safe_dump({**claim, "verified": False}))
    report = restore([logs], config_with(), out)
    assert not report.up_to_date and report.skipped_inputs == 2
    second = episodes_of(out)
    changed = second.filter(pl.col("source_path").str.ends_with("reach-0.bag"))
    assert changed["outcome"].to_list() == [None] and not changed["outcome_verified"][0]
    assert first.filter(pl.col("source_path").str.ends_with("reach-0.bag"))["outcome_verified"][0]
    sources = {s["log"]: s for s in read_manifest(out)["sources"]}
    assert sources[str(logs / "reach-0.bag")]["sidecars"][0]["path"] == str(sidecar)


def test_a_bad_sidecar_does_not_poison_the_cache(tmp_path, reaching_logs):
    logs = tmp_path / "logs"
    shutil.copytree(reaching_logs, logs)
    sidecar = logs / "reach-1.outcome.yaml"
    good = sidecar.read_text()
    sidecar.write_text(good.replace("round: 0", "round: -1"))
    out = tmp_path / "out"
    assert restore([logs], config_with(), out).quarantined == 1
    (row,) = quarantine_of(out).to_dicts()
    assert row["stage"] == "outcome" and "round" in row["reason"]
    sidecar.write_text(good)
    report = restore([logs], config_with(), out)
    assert report.quarantined == 0 and report.episodes == 3


def test_a_copy_from_another_path_is_recorded_under_its_own_path(tmp_path, reaching_logs):
    out = tmp_path / "out"
    restore([reaching_logs / "reach-2.bag"], config_with(), out)
    moved = tmp_path / "moved"
    moved.mkdir()
    for name in ("reach-2.bag", "reach-2.outcome.yaml"):
        shutil.copy(reaching_logs / name, moved / name)
    restore([moved / "reach-2.bag"], config_with(), out)
    assert episodes_of(out)["source_path"].to_list() == [str(moved / "reach-2.bag")]


@pytest.mark.parametrize(
    "value, key",
    [("t_max_s: .inf", "t_max_s"), ("round: 2147483648", "round"), ("round: -1", "round")],
)
def test_out_of_range_sidecar_values_are_outcome_errors(tmp_path, reaching_logs, value, key):
    logs = tmp_path / "logs"
    logs.mkdir()
    for name in ("reach-0.bag", "reach-0.outcome.yaml"):
        shutil.copy(reaching_logs / name, logs / name)
    sidecar = logs / "reach-0.outcome.yaml"
    sidecar.write_text("\n".join(_override(sidecar.read_text(), value)) + "\n")
    restore([logs], config_with(), tmp_path / "out")
    (row,) = quarantine_of(tmp_path / "out").to_dicts()
    assert row["stage"] == "outcome" and key in row["reason"], row


def _override(text: str, line: str) -> list[str]:
    """The YAML lines with ``line``'s key set to its value (the last occurrence wins)."""
    key = line.split(":")[0]
    return [entry for entry in text.splitlines() if not entry.startswith(f"{key}:")] + [line]


def test_a_sidecar_template_may_not_leave_the_log_directory():
    for template in ("../{stem}.yaml", "/etc/{stem}.yaml"):
        with pytest.raises(ConfigError, match="outcome.sidecar"):
            config_with({"outcome.sidecar": template})


def test_a_yaml_error_names_the_place_not_the_content(tmp_path, reaching_logs):
    logs = tmp_path / "logs"
    logs.mkdir()
    shutil.copy(reaching_logs / "reach-0.bag", logs / "reach-0.bag")
    (logs / "reach-0.outcome.yaml").write_text("success: true\nprivate note: [api-key-123\n")
    restore([logs], config_with(), tmp_path / "out")
    (row,) = quarantine_of(tmp_path / "out").to_dicts()
    assert "not valid YAML at line" in row["reason"]
    assert "api-key-123" not in row["reason"]


def _frame(data: bytes) -> bytes:
    length = struct.pack("<Q", len(data))
    return (
        length + struct.pack("<I", masked_crc(length)) + data + struct.pack("<I", masked_crc(data))
    )


def test_one_odd_rlds_record_costs_its_episode_not_the_shard(tmp_path):
    """A record with valid CRCs whose instruction is not UTF-8: that episode is quarantined,
    the other 24 are restored."""
    dataset = tmp_path / "bridge"
    shutil.copytree(BRIDGE, dataset)
    (shard,) = dataset.glob("*.tfrecord-*")
    records = [r for r in read_records(shard) if isinstance(r, Record)]
    instruction = next(RldsDataset(BRIDGE).episodes("train")).steps["language_instruction"][0]
    first = bytearray(records[0].data)
    at = first.find(instruction.encode())
    assert at > 0
    first[at] = 0xFF  # same length: the protobuf stays well formed
    shard.write_bytes(_frame(bytes(first)) + b"".join(_frame(bytes(r.data)) for r in records[1:]))
    config = load_config(ROOT / "manifests" / "sources" / "oxe" / "bridge.yaml")
    report = restore([dataset], config, tmp_path / "out")
    assert report.episodes == 24
    rows = quarantine_of(tmp_path / "out").filter(pl.col("episode_key").str.starts_with("record"))
    assert rows.height == 1 and "utf-8" in rows["reason"][0].lower()


def test_verify_names_a_shard_whose_bytes_changed(tmp_path, reaching_logs):
    out = tmp_path / "out"
    restore([reaching_logs], config_with(), out)
    runner = CliRunner()
    clean = runner.invoke(app, ["verify", str(out)])
    assert clean.exit_code == 0, clean.output
    assert "match the manifest" in clean.output
    (shard,) = out.glob("*/steps-*.parquet")
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0x01  # same size: only the hash can tell
    shard.write_bytes(bytes(data))
    assert [p.path for p in verify(out).problems] == [shard]
    flipped = runner.invoke(app, ["verify", str(out)])
    assert flipped.exit_code == 1
    assert shard.name in flipped.output and "sha256" in flipped.output
    assert runner.invoke(app, ["verify", str(tmp_path)]).exit_code == 2  # no manifest


def test_a_rerun_rewrites_a_shard_whose_bytes_changed(tmp_path, reaching_logs):
    out = tmp_path / "out"
    restore([reaching_logs], config_with(), out)
    (shard,) = out.glob("*/steps-*.parquet")
    clean = shard.read_bytes()
    data = bytearray(clean)
    data[len(data) // 2] ^= 0x01  # same size: the old skip check compared sizes only
    shard.write_bytes(bytes(data))
    report = restore([reaching_logs], config_with(), out)
    assert not report.up_to_date
    assert shard.read_bytes() == clean
    assert restore([reaching_logs], config_with(), out).up_to_date


def test_an_rlds_shard_short_of_its_declared_episodes_says_so(tmp_path):
    """Cut at a record boundary, the framing and every CRC are intact: only the count in
    dataset_info.json shows that five episodes are gone."""
    dataset = tmp_path / "bridge"
    shutil.copytree(BRIDGE, dataset)
    (shard,) = dataset.glob("*.tfrecord-*")
    records = [r for r in read_records(shard) if isinstance(r, Record)]
    shard.write_bytes(b"".join(_frame(bytes(r.data)) for r in records[:20]))
    config = load_config(ROOT / "manifests" / "sources" / "oxe" / "bridge.yaml")
    report = restore([dataset], config, tmp_path / "out")
    assert report.episodes == 20
    reasons = quarantine_of(tmp_path / "out")["reason"].to_list()
    assert any("declares 25 episodes, 20 records read" in r for r in reasons), reasons


def test_restore_and_label_refuse_directories_that_hold_something_else(tmp_path, reaching_logs):
    lerobot = tmp_path / "lerobot"
    (lerobot / "meta").mkdir(parents=True)
    (lerobot / "meta" / "info.json").write_text("{}")
    with pytest.raises(OutputError, match="LeRobot dataset"):
        restore([reaching_logs], config_with(), lerobot)
    someones = tmp_path / "someones"
    someones.mkdir()
    (someones / "thesis.tex").write_text("months of work")
    with pytest.raises(OutputError, match="holds no fierce dataset"):
        restore([reaching_logs], config_with(), someones)
    dataset = tmp_path / "dataset"
    restore([reaching_logs], config_with(), dataset)
    manifest = (dataset / "manifest.json").read_bytes()
    with pytest.raises(OutputError, match="holds fierce dataset, not samples"):
        label_dataset(dataset, dataset)  # the samples would have replaced its manifest
    assert (dataset / "manifest.json").read_bytes() == manifest
    other = config_with({"source": "another_arm"})
    with pytest.raises(OutputError, match="--overwrite"):
        restore([reaching_logs], other, dataset)
    assert restore([reaching_logs], other, dataset, overwrite=True).episodes == 3
    assert read_manifest(dataset)["config"]["source"] == "another_arm"
    assert (someones / "thesis.tex").read_text() == "months of work"
