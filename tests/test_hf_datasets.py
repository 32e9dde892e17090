"""Shards load with Hugging Face datasets' Parquet builder, with the documented columns."""

from __future__ import annotations

import json

import numpy as np
import polars as pl
import pytest

from fierce_data.dataset.schema import EPISODE_SCHEMA
from fierce_data.demo import SAMPLE, SAMPLE_CONFIG
from fierce_data.restore.run import restore
from fierce_data.source_config import load_config


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("hf") / "dataset"
    logs = sorted(p for p in SAMPLE.iterdir() if p.is_dir())[:6]
    restore(logs, load_config(SAMPLE_CONFIG), out)
    return out


def test_load_dataset_parquet_reads_steps_and_episodes(dataset, tmp_path, monkeypatch):
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    import datasets

    manifest = json.loads((dataset / "manifest.json").read_text())  # as the README does it
    files: dict[str, list[str]] = {}
    for f in manifest["files"]:
        if f["table"] == "step":
            files.setdefault(f["split"], []).append(str(dataset / f["path"]))
    loaded = datasets.load_dataset("parquet", data_files=files, cache_dir=str(tmp_path / "c"))
    splits = sorted(files)
    assert set(splits) == set(manifest["counts"]["by_split"])
    shards = pl.read_parquet(dataset / "*" / "steps-*.parquet")
    assert sum(len(loaded[s]) for s in splits) == len(shards)
    train = loaded[splits[0]]
    assert {
        "parent_id",
        "step",
        "timestamp_ns",
        "valid",
        "camera_corner",
        "state",
        "command",
        "chunk",
        "chunk_length",
        "decision",
        "remaining_steps",
    } <= set(train.column_names)
    assert train.features["chunk"].length == 8  # fixed H x D stays fixed
    row = train[0]
    mine = shards.filter(
        (pl.col("parent_id") == row["parent_id"]) & (pl.col("step") == row["step"])
    )
    assert np.allclose(np.array(row["chunk"]), np.array(mine["chunk"][0].to_list()))
    assert row["camera_corner"] == mine["camera_corner"][0]  # encoded frame bytes as stored
    episodes = datasets.load_dataset(
        "parquet",
        data_files=str(dataset / "*" / "episodes.parquet"),
        split="train",
        cache_dir=str(tmp_path / "c"),
    )
    assert set(EPISODE_SCHEMA.names) <= set(episodes.column_names)


def test_valid_steps_become_torch_tensors(dataset, tmp_path, monkeypatch):
    """Invalid steps hold nulls (nothing is zero-filled); filtered on ``valid``, the rows
    convert to tensors as the README says."""
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    import datasets
    import torch

    files = [str(p) for p in sorted(dataset.glob("*/steps-*.parquet"))]
    steps = datasets.load_dataset(
        "parquet", data_files=files, split="train", cache_dir=str(tmp_path / "c")
    )
    invalid = steps.filter(lambda row: not row["valid"])
    columns = ("state", "command", "camera_corner")  # the sample's required streams
    assert len(invalid) and all(any(row[c] is None for c in columns) for row in invalid)
    train = steps.filter(lambda row: row["valid"]).with_format("torch")
    row = train[0]
    assert isinstance(row["state"], torch.Tensor) and row["state"].dtype == torch.float32
