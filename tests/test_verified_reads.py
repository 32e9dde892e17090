"""Nothing corrupt flows on: every stage that reads a dataset or a sample directory checks it
against its manifest first and refuses a changed file by name (exit 2), also when the change
kept the file's size and modification time."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.main import app
from fierce_data.dataset.verify import VerifyError, ensure_verified
from fierce_data.label.run import label_dataset
from fierce_data.restore.run import restore
from fierce_data.sim.reaching import ReachingEpisode, write_reaching_log
from fierce_train.data.datasets import SampleStream

from .conftest import config_with

runner = CliRunner()


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("verified")
    logs = root / "logs"
    logs.mkdir()
    for seed in range(4):
        write_reaching_log(logs, f"r{seed}", "ros1", ReachingEpisode(seed=seed, duration_s=1.5))
    restore([logs], config_with(), root / "dataset")
    label_dataset(root / "dataset", root / "samples")
    return root / "dataset", root / "samples"


def flip_keeping_mtime(path: Path) -> None:
    """One bit of ``path`` flipped in place, its size and modification time as they were."""
    before = path.stat()
    with path.open("r+b") as handle:
        handle.seek(before.st_size // 2)
        byte = handle.read(1)[0]
        handle.seek(before.st_size // 2)
        handle.write(bytes([byte ^ 0x01]))
    os.utime(path, ns=(before.st_atime_ns, before.st_mtime_ns))
    after = path.stat()
    assert (after.st_size, after.st_mtime_ns) == (before.st_size, before.st_mtime_ns)


def _copy(source: Path, target: Path) -> Path:
    shutil.copytree(source, target)
    ensure_verified(target)  # a clean check first: its stamp is what the flip must not pass
    return target


@pytest.mark.parametrize(
    "command",
    [
        ["label", "{d}", "--out", "{o}"],
        ["export", "lerobot", "{d}", "--out", "{o}"],
        ["audit", "{d}"],
        ["split", "check", "{d}"],
    ],
    ids=["label", "export", "audit", "split-check"],
)
def test_a_stage_refuses_a_dataset_with_a_flipped_shard(written, tmp_path, command):
    dataset = _copy(written[0], tmp_path / "dataset")
    shard = sorted(dataset.glob("*/steps-*.parquet"))[0]
    flip_keeping_mtime(shard)
    out = tmp_path / "out"
    args = [a.format(d=dataset, o=out) for a in command]
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    (line,) = result.output.strip().splitlines()
    assert line.startswith("error: ") and f"{shard}: sha256 differs" in line, line
    assert not out.exists()


def test_the_label_stage_refuses_a_flipped_shard_in_the_library_too(written, tmp_path):
    dataset = _copy(written[0], tmp_path / "dataset")
    episodes = sorted(dataset.glob("*/episodes.parquet"))[0]
    flip_keeping_mtime(episodes)
    with pytest.raises(VerifyError, match=rf"{episodes}: sha256 differs"):
        label_dataset(dataset, tmp_path / "samples")


def test_the_loader_refuses_a_sample_shard_flipped_after_a_clean_check(written, tmp_path):
    samples = _copy(written[1], tmp_path / "samples")
    shard = sorted(samples.glob("*/samples-*.parquet"))[0]
    split = shard.parent.name
    SampleStream(samples, split, frame_size=8)  # reads, the stamp is current
    flip_keeping_mtime(shard)
    with pytest.raises(VerifyError, match=rf"{shard}: sha256 differs"):
        SampleStream(samples, split, frame_size=8)


def test_masks_and_export_labels_refuse_a_flipped_sample_directory(written, tmp_path):
    samples = _copy(written[1], tmp_path / "samples")
    shard = sorted(samples.glob("*/samples-*.parquet"))[0]
    flip_keeping_mtime(shard)
    result = runner.invoke(app, ["masks", str(samples)])
    assert result.exit_code == 2 and f"{shard}: sha256 differs" in result.output, result.output
    out = tmp_path / "export"
    result = runner.invoke(
        app, ["export", "lerobot", str(written[0]), "--out", str(out), "--labels", str(samples)]
    )
    assert result.exit_code == 2 and f"{shard}: sha256 differs" in result.output, result.output
    assert not out.exists()


def test_an_unchanged_copy_is_checked_once(written, tmp_path, monkeypatch):
    """The stamp is what makes verifying before every read cheap: a second read of an
    unchanged directory hashes nothing."""
    from fierce_data.dataset import verify

    dataset = _copy(written[0], tmp_path / "dataset")
    hashed = []
    monkeypatch.setattr(verify, "sha256_file", lambda p: hashed.append(p) or "")
    verify.read_manifest(dataset)
    assert hashed == []
