"""Shards load with Hugging Face datasets' Parquet builder, with the documented columns."""

from __future__ import annotations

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

    splits = sorted(p.name for p in dataset.iterdir() if (p / "episodes.parquet").exists())
    files = {s: sorted(str(p) for p in (dataset / s).glob("steps-*.parquet")) for s in splits}
    loaded = datasets.load_dataset("parquet", data_files=files, cache_dir=str(tmp_path / "c"))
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
