"""The simulator corpus: regenerated with MetaWorld here (select with ``-m sim``)."""

from __future__ import annotations

import hashlib

import numpy as np
import polars as pl
import pytest
import yaml
from rosbags.highlevel import AnyReader

from fierce_data.restore.run import restore
from fierce_data.sim.peg_insert import TOPICS, CorpusSpec, PolicySpec, generate_corpus
from fierce_data.source_config import load_config

from .conftest import ROOT, episodes_of, steps_of

pytestmark = pytest.mark.sim

CONFIG = ROOT / "manifests" / "sources" / "metaworld_peg_insert_side.yaml"
TINY = CorpusSpec(
    seed=3,
    rollouts=4,
    image_size=64,
    policies=(PolicySpec("careful", 0, 0.3), PolicySpec("clumsy", 1, 2.5)),  # 2.5 never succeeds
    interventions=(),
    unverified=(),
    branch_rollouts=(0,),
    candidates=2,
    repeats=2,
)


def _digests(directory):
    return {
        str(p.relative_to(directory)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(directory.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("sim")
    summary = generate_corpus(root / "a", TINY)
    return root, summary


def test_generation_is_deterministic_for_a_seed(tiny):
    root, _ = tiny
    generate_corpus(root / "b", TINY)
    assert _digests(root / "a") == _digests(root / "b")


def test_tiny_corpus_has_both_outcomes_and_a_branch_set(tiny):
    root, summary = tiny
    sidecars = [yaml.safe_load(p.read_text()) for p in sorted((root / "a").glob("*.outcome.yaml"))]
    assert {s["success"] for s in sidecars} == {True, False}
    assert {s["termination"] for s in sidecars} == {"success", "deadline"}
    assert all(s["verified"] and s["t_max_s"] == 6.25 for s in sidecars)
    assert summary["branch_sets"] == 1 and summary["branch_rows"] == 2
    branches = pl.read_parquet(root / "a" / "branches.parquet")
    assert branches["candidate_kind"].to_list() == ["nominal", "release"]


def test_restored_commands_are_what_the_simulator_received(tiny, tmp_path):
    root, _ = tiny
    out = tmp_path / "out"
    report = restore([root / "a"], load_config(CONFIG), out)
    assert (report.episodes, report.quarantined) == (4, 0)
    episodes = episodes_of(out)
    steps = steps_of(out)
    for episode in episodes.iter_rows(named=True):
        with AnyReader([root / "a" / episode["source_path"].rsplit("/", 1)[-1]]) as reader:
            connections = [c for c in reader.connections if c.topic == TOPICS["command"]]
            sent = np.array(
                [
                    reader.deserialize(raw, c.msgtype).data
                    for c, _, raw in reader.messages(connections=connections)
                ]
            )
        rows = steps.filter((pl.col("parent_id") == episode["parent_id"]) & pl.col("decision"))
        executed = []
        for chunk, length in zip(rows["chunk"].to_list(), rows["chunk_length"], strict=True):
            executed += [row for row in chunk[:length]]
        executed = np.array(executed, dtype=np.float64)
        raw = executed.copy()
        raw[:, :3] /= 0.01  # canonical metres back to MetaWorld action units (1 unit = 1 cm)
        raw[:, 3] = executed[:, 3] * 2.0 - 1.0  # closedness back to [-1 open, 1 closed]
        assert raw.shape == sent.shape  # every command sent, once, in order, none invented
        assert np.allclose(raw, sent, atol=1e-5)
