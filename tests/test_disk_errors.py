"""A full disk (or quota) while fierce writes: the failing process removes its temporary file,
and the error names the file being written and says what ran out; a worker that runs out of
memory is quarantined saying so, not ``MemoryError: ``."""

from __future__ import annotations

import errno
import os
import subprocess

import numpy as np
import pyarrow as pa
import pyarrow.ipc
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from cli.main import app
from fierce_data.dataset import shards
from fierce_data.restore import run
from fierce_data.restore.run import RestoreTask, restore, worker_died
from fierce_data.sim.reaching import ReachingEpisode, write_reaching_log

from .conftest import EXAMPLE_CONFIG, config_with, quarantine_of

# what pyarrow raises when the disk fills: errno only in the text, no file name
ARROW_FULL = "Error writing bytes to file. Detail: [errno 28] No space left on device"


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    logs = tmp_path_factory.mktemp("logs")
    for seed in range(2):
        write_reaching_log(logs, f"r{seed}", "ros1", ReachingEpisode(seed=seed, duration_s=1.5))
    return logs


def _restore_cli(logs, out):
    return CliRunner().invoke(
        app, ["restore", str(logs), "-c", str(EXAMPLE_CONFIG), "-o", str(out)]
    )


def _temporary_files(root):
    return sorted(str(p) for p in root.rglob("*") if p.name.endswith((".tmp", ".partial")))


def _one_line_naming_a_file_of(result, out) -> str:
    """The run failed (exit 1) with one ``error:`` line naming a final file under ``out``
    and saying the disk is full; no traceback."""
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output
    (line,) = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert "no space left on device" in line.lower(), line
    named = line.removeprefix("error: ").split(": ")[0]
    assert named.startswith(str(out) + os.sep), line
    assert not os.path.basename(named).startswith("."), line  # not a temporary name
    return named


def _mount_tmpfs(where, size: int) -> None:
    where.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "fierce-full", str(where)],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, f"mount -t tmpfs failed as root: {done.stderr}"


def _disk_use(root) -> int:
    return sum(p.stat().st_blocks * 512 for p in root.rglob("*") if p.is_file())


@pytest.mark.parametrize("fraction", [0.1, 0.7])
def test_a_really_full_disk_during_restore_is_one_line_naming_the_file(tmp_path, logs, fraction):
    """A real tmpfs too small for the dataset: one line naming the file, exit 1, no temporary
    file left. Mounting needs root (CI runs as root); as another user only the patched tests
    below run."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root; the patched full-disk tests below still run")
    assert _restore_cli(logs, tmp_path / "whole").exit_code == 0
    size = max(8192, int(_disk_use(tmp_path / "whole") * fraction) // 4096 * 4096)
    disk = tmp_path / "disk"
    _mount_tmpfs(disk, size)
    result = None
    try:
        out = disk / "out"
        result = _restore_cli(logs, out)
        assert _temporary_files(out) == []
        _one_line_naming_a_file_of(result, out)
    finally:
        del result  # its traceback holds memory maps of the work files
        subprocess.run(["umount", "-l", str(disk)], check=False)


def test_a_full_disk_writing_a_shard_is_one_line_naming_it(tmp_path, logs, monkeypatch):
    """The disk fills while a step shard is streamed: its ParquetWriter is abandoned, its
    temporary file removed, and the message names the shard."""
    real = pq.ParquetWriter.write_table

    def fills(self, table, *args, **kwargs):
        real(self, table, *args, **kwargs)  # some bytes are on disk by now
        if os.path.basename(str(self.where)).startswith(".steps-"):
            raise OSError(errno.ENOSPC, ARROW_FULL)

    monkeypatch.setattr(pq.ParquetWriter, "write_table", fills)
    out = tmp_path / "out"
    result = _restore_cli(logs, out)
    assert _temporary_files(out) == []
    named = _one_line_naming_a_file_of(result, out)
    assert named == str(out / "train" / "steps-00000.parquet")


def _half_then_full(real):
    def write(self, data, *args, **kwargs):
        real(self, data[: len(data) // 2], *args, **kwargs)
        raise OSError(errno.ENOSPC, "No space left on device")  # as Path.write_bytes: no name

    return write


def test_atomic_write_bytes_on_a_full_disk_removes_its_temporary_and_names_the_file(
    tmp_path, monkeypatch
):
    monkeypatch.setattr(shards.Path, "write_bytes", _half_then_full(shards.Path.write_bytes))
    target = tmp_path / "d" / "manifest.json"
    with pytest.raises(OSError) as raised:
        shards.atomic_write_json(target, {"a": 1})
    assert raised.value.errno == errno.ENOSPC and raised.value.filename == str(target)
    assert "no space left on device" in raised.value.strerror
    assert list((tmp_path / "d").iterdir()) == []


def test_write_table_atomic_on_a_full_disk_names_the_file(tmp_path, monkeypatch):
    """pyarrow's error: the errno only in its text (an ArrowIOError without errno)."""

    def fails(self, table, *args, **kwargs):
        raise OSError(ARROW_FULL)

    monkeypatch.setattr(pq.ParquetWriter, "write_table", fails)
    target = tmp_path / "d" / "episodes.parquet"
    with pytest.raises(OSError) as raised:
        shards.write_table_atomic(target, pa.table({"a": [1, 2, 3]}))
    assert raised.value.filename == str(target) and raised.value.errno == errno.ENOSPC
    assert "no space left on device" in raised.value.strerror
    assert list((tmp_path / "d").iterdir()) == []


def test_write_ipc_atomic_on_a_full_disk_removes_its_temporary(tmp_path, monkeypatch):
    real = pyarrow.ipc.RecordBatchFileWriter.write_table

    def fills(self, table, *args, **kwargs):
        real(self, table, *args, **kwargs)
        raise OSError(errno.EDQUOT, "Disk quota exceeded")

    monkeypatch.setattr(pyarrow.ipc.RecordBatchFileWriter, "write_table", fills)
    target = tmp_path / "d" / "episode-0.arrow"
    with pytest.raises(OSError) as raised:
        shards.write_ipc_atomic(target, pa.table({"a": np.arange(1000)}))
    assert raised.value.filename == str(target) and raised.value.errno == errno.EDQUOT
    assert "disk quota exceeded" in raised.value.strerror
    assert list((tmp_path / "d").iterdir()) == []


def test_a_shard_writer_abandons_its_file_when_a_row_group_fails(tmp_path, monkeypatch):
    real = pq.ParquetWriter.write_table
    calls = []

    def second_fails(self, table, *args, **kwargs):
        real(self, table, *args, **kwargs)
        if os.path.basename(str(self.where)).startswith(".steps-"):  # not _leaf_paths' buffer
            calls.append(self.where)
        if len(calls) == 2:
            raise OSError(ARROW_FULL)

    monkeypatch.setattr(pq.ParquetWriter, "write_table", second_fails)
    monkeypatch.setattr(shards, "ROW_GROUP_BYTES", 1)  # row groups of MIN_ROW_GROUP_ROWS
    table = pa.table({"parent_id": ["p"] * 64, "x": np.arange(64, dtype=np.float64)})
    writer = shards.ShardWriter(tmp_path, "train", table.schema)
    writer.write(table)  # one row group
    with pytest.raises(OSError) as raised:
        writer.write(table)
    assert raised.value.filename == str(tmp_path / "train" / "steps-00000.parquet")
    assert list((tmp_path / "train").iterdir()) == [] and writer.writer is None


def test_a_snapshot_on_a_full_disk_leaves_no_temporary_weights(tmp_path, monkeypatch):
    import torch

    from fierce_train.evaluator import snapshot

    def fills(state, filename, metadata=None):
        with open(filename, "wb") as sink:
            sink.write(b"half the weights")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(snapshot, "save_file", fills)
    with pytest.raises(OSError) as raised:
        snapshot.save_snapshot(tmp_path / "snap", torch.nn.Linear(2, 2), None, {})
    assert raised.value.filename == str(tmp_path / "snap" / snapshot.WEIGHTS)
    assert list((tmp_path / "snap").iterdir()) == []


def test_a_log_whose_restore_runs_out_of_memory_is_quarantined_saying_so(
    tmp_path, logs, monkeypatch
):
    def out_of_memory(path, config, sha256):
        raise MemoryError()  # as Python raises it: no message

    monkeypatch.setitem(run.RESTORERS, "rosbag", out_of_memory)
    report = restore([logs], config_with(), tmp_path / "out")
    assert report.quarantined == 2
    reasons = quarantine_of(tmp_path / "out")["reason"].to_list()
    assert all("ran out of memory (MemoryError)" in reason for reason in reasons), reasons


def test_a_worker_that_died_of_memory_is_quarantined_saying_so(tmp_path):
    task = RestoreTask(str(tmp_path / "a.bag"), config_with(), str(tmp_path / "work"))
    (quarantined,) = worker_died(task, MemoryError()).quarantine
    reason = quarantined["reason"]
    assert "ran out of memory" in reason and not reason.rstrip().endswith(":"), reason
    (other,) = worker_died(task, RuntimeError()).quarantine
    assert "RuntimeError (no message)" in other["reason"]


def test_a_full_disk_writing_the_output_journal_names_it(tmp_path, monkeypatch):
    from fierce_data.dataset.output import JOURNAL, OutputFiles

    def full(self, data, *args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")  # as Path.write_text: no name

    monkeypatch.setattr(shards.Path, "write_text", full)
    with pytest.raises(OSError) as raised:
        OutputFiles(tmp_path / "out")
    assert raised.value.filename == str(tmp_path / "out" / JOURNAL)
    assert raised.value.errno == errno.ENOSPC and "no space left" in raised.value.strerror
