"""Damaged copies of every input kind through restore (tests/mutation_harness.py): no crash,
no hang, no accounting failure, nothing silently wrong where the format carries a checksum or
a count, and the clean inputs restore identically all along."""

from __future__ import annotations

import pytest

from .mutation_harness import FAILURES, run, table

BASES = {
    *("ros1", "ros2_sqlite3", "ros2_mcap", "mcap_crc", "rlds", "lerobot", "sidecar", "config"),
    "dataset",
}


def _check(summary: dict, count: int) -> None:
    assert set(summary["by_base"]) == BASES
    assert sum(sum(c.values()) for c in summary["by_base"].values()) == count
    totals = {f: sum(c.get(f, 0) for c in summary["by_base"].values()) for f in FAILURES}
    assert totals == dict.fromkeys(FAILURES, 0), (table(summary), summary["failures"][:5])
    assert summary["clean_reruns"] >= count // 10 and summary["clean_rerun_differences"] == []
    # the damage was found where it mattered: every kind quarantined some of its copies
    assert all(c.get("quarantined", 0) > 0 for c in summary["by_base"].values()), table(summary)


def test_a_sample_of_mutations(tmp_path):
    _check(run(96, seed=7, lerobot=True, root=tmp_path), 96)


@pytest.mark.slow
def test_eight_hundred_mutations(tmp_path):
    _check(run(800, seed=0, lerobot=True, root=tmp_path), 800)
